"""One person among everyone in view (``--max-people 1``): everyone is tracked, one is handed on.

``OnePerson`` runs a ``PeopleTracker`` over every person the detector found, so a bystander's
detections stay the bystander's and are never fused into the subject. The subject is chosen by a
rule the first time anyone is tracked, and kept while the tracker keeps them:

- ``visible``: the person seen in the most views, ties to the one tallest in the images;
- ``largest``: the one tallest in the images (mean box height over the views that see them, px);
- ``central``: the one nearest the middle of the rig (the mean of the camera centres, world metres);
- a person id: that person, as an auto run (``--max-people auto``) of the same frame sets numbers them.

When the tracker drops the subject (unseen in two views for longer than its memory), the rule
chooses again among those tracked, and the change is recorded (``switches``) for run.json: the run
never changes person without saying so. An id rule never changes person.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mvhmr_logs.track.people import PeopleTracker
from mvhmr_logs.track.views import box_height
from mvhmr_logs.types import CameraModel, Detections


class OnePerson:
    """Everyone tracked (up to ``track_up_to``), the subject chosen by ``rule`` handed on."""

    def __init__(self, names: Sequence[str], rule: int | str, track_up_to: int) -> None:
        self.rule = rule
        self.people = PeopleTracker(names, track_up_to)
        self.subject: int | None = None
        self.switches: list[dict[str, int]] = []  # since the last take_switches: frame_index, from, to
        self._last: int | None = None  # the subject before this one (None: there was none)

    def update(self, detections: Detections, cameras: Mapping[str, CameraModel]) -> dict[int, Detections]:
        """The subject's id → their ``Detections``; empty where they are not in this frame set."""
        found = self.people.update(detections, cameras)
        if self.subject is not None and self.subject not in self.people.tracked_ids:
            self._last, self.subject = self.subject, None
        if self.subject is None and found:
            pick = choose_person(found, self.rule, self.people, cameras)
            if pick is not None:
                if self._last is not None:
                    self.switches.append(
                        {"frame_index": detections.frame_index, "from": self._last, "to": pick}
                    )
                self.subject = pick
        return {self.subject: found[self.subject]} if self.subject in found else {}

    def take_switches(self) -> list[dict[str, int]]:
        """The subject changes since the last call (oldest first), and forget them."""
        out, self.switches = self.switches, []
        return out

    def state(self) -> dict[str, Any]:
        """The people tracker's memory and the subject (ids), JSON-ready, for ``restore``."""
        return {"people": self.people.state(), "subject": self.subject, "last": self._last}

    def restore(self, state: Mapping[str, Any]) -> None:
        """Go on from ``state`` (what ``state`` gave): the same subject under the same id."""
        self.people.restore(state.get("people", {}))
        self.subject = state.get("subject")
        self._last = state.get("last")


def choose_person(
    found: Mapping[int, Detections],
    rule: int | str,
    people: PeopleTracker,
    cameras: Mapping[str, CameraModel],
) -> int | None:
    """The person id ``rule`` picks among ``found`` (id → detections), or None (an id not in view)."""
    if isinstance(rule, int):
        return rule if rule in found else None

    def views(pid: int) -> int:
        return sum(found[pid].subject(c) is not None for c in found[pid].per_camera)

    def height_px(pid: int) -> float:
        heights = [box_height(p) for c in found[pid].per_camera if (p := found[pid].subject(c)) is not None]
        return float(np.mean(heights)) if heights else 0.0

    if rule == "largest":
        return max(found, key=height_px)
    if rule == "central":
        centres = [m.center_world_m for m in cameras.values() if m.has_extrinsics]
        middle = np.mean(centres, axis=0) if centres else np.zeros(3)

        def off_centre(pid: int) -> float:
            points = people.points_of(pid)
            seen = points[np.isfinite(points).all(axis=1)] if points is not None else np.empty((0, 3))
            return float(np.linalg.norm(seen.mean(axis=0) - middle)) if len(seen) else np.inf

        return min(found, key=off_centre)
    return max(found, key=lambda pid: (views(pid), height_px(pid)))
