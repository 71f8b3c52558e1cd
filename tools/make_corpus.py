"""Render the corpus's recordings with ground truth (mvhmr_logs/eval/corpus.py) into a folder.

    python tools/make_corpus.py --out corpus/ [--only seated_desk,ring_of_8] [--frames N]

Seeded: the same files every time. Each scene is written as ``<name>.mcap`` with
``<name>.truth.json`` beside it; ``tools/corpus.py`` runs ``process`` over them. The files are a
few MB each and are not committed.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

from mvhmr_logs.body import load_body_model
from mvhmr_logs.eval.corpus import CORPUS, scene_by_name, write_scene


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", type=Path, default=Path("corpus"))
    parser.add_argument("--only", default=None, help="comma-separated scene names (default: all)")
    parser.add_argument("--frames", type=int, default=None, help="frames per scene (default: each scene's)")
    args = parser.parse_args()
    scenes = CORPUS if args.only is None else [scene_by_name(n.strip()) for n in args.only.split(",")]
    body = load_body_model("anny")
    for scene in scenes:
        if args.frames is not None:
            scene = dataclasses.replace(scene, frames=args.frames)
        t0 = time.perf_counter()
        path = write_scene(scene, args.out, body)
        seconds = time.perf_counter() - t0
        print(f"{path}: {scene.encoding}, {scene.frames} frames, {seconds:.1f} s", flush=True)


if __name__ == "__main__":
    main()
