"""The dependency order of DESIGN.md holds: no room imports a room above it or beside it.

DESIGN.md: ``geometry → body → detect / backbones → track → calib → tta → export / interop → eval →
pipeline → distributed → cli``; ``ingest``, ``types``, ``errors`` and ``config`` may be used by all.
A module may import its own room and the rooms before it; rooms that share a place (``detect`` and
``backbones``, ``export`` and ``interop``) do not import each other. Every module of the package must
belong to a room or to the shared modules, so a new top-level module has to be placed in the order.
"""

from __future__ import annotations

import ast
import fnmatch
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "mvhmr_logs"

ORDER: tuple[tuple[str, ...], ...] = (
    ("geometry",),
    ("body",),
    ("detect", "backbones"),
    ("track",),
    ("calib",),
    ("tta",),
    ("export", "interop"),
    ("eval",),
    ("pipeline",),
    ("distributed",),
    ("cli",),
)
RANK = {room: rank for rank, rooms in enumerate(ORDER) for room in rooms}
# DESIGN.md: usable by every room. They import no room themselves, or a room could reach one above it
# through them.
SHARED = {"ingest", "types", "errors", "config"}
# Not named in DESIGN.md: the package's own __init__ (its version), safe_pickle (the one pickle
# allow-list, used by body/ and backbones/ to read model files) and registry (the name → plug-in lookup
# of detect/, backbones/ and body/), and settings (ProcessOptions, which DESIGN.md places in config.py:
# a package beside it so that config.py stays under 500 lines). Treated as shared.
UNNAMED_SHARED = {"__init__", "safe_pickle", "registry", "settings"}

# Imports against the order that exist today, each with the file that holds it and why it is allowed
# for now. The test fails when an entry is no longer needed, so whoever removes the import deletes it.
# (file glob relative to mvhmr_logs/, imported module prefix): reason
KNOWN_EXCEPTIONS: dict[tuple[str, str], str] = {
    ("ingest/sample.py", "mvhmr_logs.geometry"): (
        "the sample-recording maker places its cameras with geometry.projection.look_at; it belongs "
        "with the synthetic scenes (eval/) or tools/, not in the shared ingest/"
    ),
}


def _room_of_file(rel: Path) -> str:
    return rel.parts[0].removesuffix(".py")


def _imported_modules(tree: ast.AST, rel: Path) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``tree``, deferred ones included."""
    package = ["mvhmr_logs", *rel.parts[:-1]]
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            if module == "mvhmr_logs":  # from mvhmr_logs import tta: the names may be rooms
                found += [(node.lineno, f"mvhmr_logs.{alias.name}") for alias in node.names]
            else:
                found.append((node.lineno, module))
    return found


def _target_room(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "mvhmr_logs":
        return None
    if len(parts) == 1:
        return "__init__"
    return parts[1] if parts[1] in RANK or parts[1] in SHARED | UNNAMED_SHARED else "__init__"


def _allowed(here: str, there: str) -> bool:
    if there in SHARED | UNNAMED_SHARED or there == here:
        return True
    if here in SHARED | UNNAMED_SHARED:
        return False
    return RANK[there] < RANK[here]


def _excused(rel: Path, module: str) -> tuple[str, str] | None:
    for glob, prefix in KNOWN_EXCEPTIONS:
        if fnmatch.fnmatch(rel.as_posix(), glob) and (module == prefix or module.startswith(prefix + ".")):
            return glob, prefix
    return None


def layering_offences(package: Path) -> tuple[list[str], set[tuple[str, str]]]:
    """Imports in ``package`` against the order (``file:line: imports x``) and the exceptions used."""
    offences: list[str] = []
    used: set[tuple[str, str]] = set()
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package)
        here = _room_of_file(rel)
        if here not in RANK and here not in SHARED | UNNAMED_SHARED:
            offences.append(f"{rel}: in no room of DESIGN.md ({', '.join(RANK)}, or shared)")
            continue
        for line, module in _imported_modules(ast.parse(path.read_text()), rel):
            there = _target_room(module)
            if there is None or _allowed(here, there):
                continue
            excuse = _excused(rel, module)
            if excuse is not None:
                used.add(excuse)
            else:
                offences.append(f"{rel}:{line}: {here} imports {module} ({there})")
    return offences, used


def test_rooms_import_only_rooms_below_them() -> None:
    offences, _ = layering_offences(PACKAGE)
    assert not offences, "imports against DESIGN.md's order:\n" + "\n".join(offences)


def test_known_exceptions_are_still_needed() -> None:
    """An exception whose file exists but no longer imports against the order must be deleted."""
    _, used = layering_offences(PACKAGE)
    files = [p.relative_to(PACKAGE).as_posix() for p in PACKAGE.rglob("*.py")]
    stale = [
        f"{glob} -> {prefix}"
        for glob, prefix in KNOWN_EXCEPTIONS
        if (glob, prefix) not in used and any(fnmatch.fnmatch(f, glob) for f in files)
    ]
    assert not stale, "KNOWN_EXCEPTIONS entries no longer needed (delete them):\n" + "\n".join(stale)


def _plant(root: Path, files: dict[str, str]) -> Path:
    package = root / "mvhmr_logs"
    for name, text in files.items():
        path = package / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return package


def test_checker_finds_planted_violations(tmp_path: Path) -> None:
    package = _plant(
        tmp_path,
        {
            "__init__.py": "__version__ = '0'\n",
            "geometry/rot.py": "import numpy\nfrom mvhmr_logs.types import CameraModel\n",
            "geometry/bad.py": "def f():\n    from mvhmr_logs.tta.losses import x\n",  # deferred, upwards
            "detect/peer.py": "import mvhmr_logs.backbones.base\n",  # beside it
            "track/up.py": "from mvhmr_logs import calib\n",  # calib is above track
            "calib/ok.py": "from mvhmr_logs.track.base import Tracker\nfrom mvhmr_logs import __version__\n",
            "tta/rel.py": "from ..export import parquet\n",  # relative, upwards
            "export/ok.py": "from .parquet import write\nfrom mvhmr_logs.tta import run_tta\n",
            "eval/ok.py": "from mvhmr_logs.interop.bvh import write_bvh\n",
            "pipeline/run.py": "from mvhmr_logs.eval import demo\n",
            "distributed/ok.py": "from mvhmr_logs.pipeline.run import process\n",
            "cli.py": "from mvhmr_logs.distributed import run_distributed\n",
            "config.py": "from mvhmr_logs.body import load_body_model\n",  # shared imports a room
            "errors.py": "from mvhmr_logs.types import CameraModel\n",
            "stray.py": "x = 1\n",  # a module in no room
        },
    )
    offences, used = layering_offences(package)
    assert used == set()
    assert sorted(offences) == sorted(
        [
            "geometry/bad.py:2: geometry imports mvhmr_logs.tta.losses (tta)",
            "detect/peer.py:1: detect imports mvhmr_logs.backbones.base (backbones)",
            "track/up.py:1: track imports mvhmr_logs.calib (calib)",
            "tta/rel.py:1: tta imports mvhmr_logs.export (export)",
            "config.py:1: config imports mvhmr_logs.body (body)",
            f"stray.py: in no room of DESIGN.md ({', '.join(RANK)}, or shared)",
        ]
    )


def test_checker_applies_known_exceptions_to_their_files_only(tmp_path: Path) -> None:
    package = _plant(
        tmp_path,
        {
            "ingest/sample.py": "from mvhmr_logs.geometry.projection import look_at\n",
            "ingest/source.py": "from mvhmr_logs.geometry.projection import look_at\n",
            "pipeline/stages.py": "from mvhmr_logs.cli import main\n",
        },
    )
    offences, used = layering_offences(package)
    assert used == {("ingest/sample.py", "mvhmr_logs.geometry")}
    assert sorted(offences) == [
        "ingest/source.py:1: ingest imports mvhmr_logs.geometry.projection (geometry)",
        "pipeline/stages.py:1: pipeline imports mvhmr_logs.cli (cli)",
    ]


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
