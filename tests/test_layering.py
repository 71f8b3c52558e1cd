"""The dependency order of DESIGN.md holds: no room imports a room above it."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "mvhmr_logs"
# distributed/ sits below pipeline: pipeline hands the runner its worker function
RANK = {"geometry": 0, "body": 1, "detect": 2, "backbones": 2, "tta": 3, "eval": 3.5, "export": 4,
        "interop": 4, "distributed": 4.5, "pipeline": 5, "cli": 6}
ANYWHERE = {"ingest", "types", "errors", "config", "safe_pickle", "registry", "__init__"}


def _room(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "mvhmr_logs" or len(parts) < 2:
        return None
    return parts[1]


def test_rooms_import_only_rooms_below_them() -> None:
    offences = []
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE)
        here = rel.parts[0].removesuffix(".py")
        if here in ANYWHERE or here not in RANK:
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            for name in names:
                there = _room(name)
                if there is None or there in ANYWHERE or there == here or there not in RANK:
                    continue
                if RANK[there] > RANK[here] or (RANK[there] == RANK[here] and there != here):
                    offences.append(f"{rel}: imports {name}")
    assert not offences, "imports against DESIGN.md's order:\n" + "\n".join(offences)


def test_core_rooms_do_no_io_imports() -> None:
    """geometry/, body/ and tta/ import no recording or export libraries."""
    forbidden = ("mcap", "rerun", "pyarrow", "cv2")
    offences = []
    for room in ("geometry", "body", "tta"):
        for path in (PACKAGE / room).rglob("*.py"):
            tree = ast.parse(path.read_text())
            for node in ast.walk(tree):
                mods = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                    [node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
                offences += [f"{path.name}: {m}" for m in mods if m.split(".")[0] in forbidden]
    assert not offences, offences
