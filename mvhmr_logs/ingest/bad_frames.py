"""A bad frame costs a frame: views whose image does not decode are dropped from their frame set.

An undecodable or truncated image (a damaged JPEG, a raw image of the wrong size)
makes ``LazyImage.decode`` raise ``InputError``. :func:`drop_undecodable_views`
decodes each view of a frame set once (the recording's images keep what they
decoded, so the detector does not decode again) and hands back the frame set
without the views that failed, counting each under :func:`reason` — one entry
per camera in ``run.json``'s ``skipped_by_reason`` — so the run goes on.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping

from mvhmr_logs.errors import InputError
from mvhmr_logs.types import FrameSet

_PREFIX = "image does not decode: "


def reason(camera: str) -> str:
    """The ``skipped_by_reason`` key counting ``camera``'s dropped views."""
    return f"{_PREFIX}{camera}"


def drop_undecodable_views(fs: FrameSet, skip: Callable[[str], None]) -> FrameSet:
    """``fs`` without the views whose image does not decode; ``skip(reason)`` is called once per
    dropped view. The frame set comes back unchanged (the same object) when every view decodes."""
    bad = []
    for camera, image in fs.images.items():
        try:
            image.decode()
        except InputError:
            bad.append(camera)
            skip(reason(camera))
    if not bad:
        return fs
    keep = [c for c in fs.images if c not in bad]
    return dataclasses.replace(
        fs,
        images={c: fs.images[c] for c in keep},
        cameras={c: fs.cameras[c] for c in keep if c in fs.cameras},
        stamps_ns={c: fs.stamps_ns[c] for c in keep if c in fs.stamps_ns},
    )


def decode_warnings(skipped: Mapping[str, int]) -> list[str]:
    """One warning per camera that had views dropped, from a run's skip counters."""
    return [
        f"camera {key[len(_PREFIX):]}: {n} image(s) did not decode; those views were left out of "
        "their frame sets (the rest of each frame set was used)"
        for key, n in sorted(skipped.items())
        if key.startswith(_PREFIX) and n
    ]
