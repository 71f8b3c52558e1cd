"""What a batch runs: the recordings given (files, or every ``*.mcap`` below a folder), each one's
output folder, and each one's settings (``--config``, then the ``mvhmr.toml`` of every folder from
the batch's root down to the recording's, nearest last, then the flags).

A folder's ``mvhmr.toml`` overrides its parent's the way Pose2Sim's trial configs override the
session's: keys as in ``--config`` files (``[process]`` optional, ``[tta]`` and ``[tta.weights]``
merged key by key).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.settings import ProcessOptions, load_options

FOLDER_CONFIG = "mvhmr.toml"
OUTPUT_SUFFIX = ".mvhmr"


@dataclass(frozen=True)
class BatchJob:
    """One recording of a batch: where it is, where its outputs go, which ``mvhmr.toml`` files
    (root first) set its settings."""

    path: Path
    output: Path
    configs: tuple[Path, ...]


@dataclass(frozen=True)
class BatchPlan:
    """The batch's recordings in the order they run, and the folder its ``batch.json`` goes to."""

    jobs: tuple[BatchJob, ...]
    root: Path


def plan_batch(inputs: Sequence[str | Path], out_root: str | Path | None = None) -> BatchPlan:
    """The recordings of ``inputs`` (MCAP files, and folders: every ``*.mcap`` below them in name
    order), each into ``<stem>.mvhmr/`` beside it, or with ``out_root`` into ``out_root`` mirroring
    the tree below the folder it was found in. Raises ``InputError`` for a missing input or a folder
    with no MCAP, ``ConfigError`` when two recordings would write one folder."""
    found: list[tuple[Path, Path]] = []  # (recording, the folder its tree and configs start at)
    for given in map(Path, inputs):
        if given.is_dir():
            below = sorted(given.rglob("*.mcap"), key=lambda p: p.relative_to(given).parts)
            below = [p for p in below if p.is_file() and not _inside_output(p, given)]
            if not below:
                raise InputError(f"{given}: no *.mcap recordings in this folder or below it")
            found += [(p, given) for p in below]
        elif given.is_file():
            found.append((given, given.parent))
        else:
            raise InputError(f"{given}: no such recording or folder")
    jobs, seen = [], {}
    for path, top in found:
        rel = path.parent.relative_to(top)
        folder = Path(out_root) / rel if out_root is not None else path.parent
        output = folder / (path.stem + OUTPUT_SUFFIX)
        key = os.path.abspath(output)
        if key in seen:
            if os.path.abspath(seen[key]) == os.path.abspath(path):
                continue  # given twice (a file and its folder): run once
            raise ConfigError(f"{seen[key]} and {path} would both write {output}; give -o ROOT per batch")
        seen[key] = path
        jobs.append(BatchJob(path, output, _configs_between(top, path.parent)))
    if out_root is not None:
        root = Path(out_root)
    else:
        root = Path(os.path.commonpath([os.path.abspath(top) for _, top in found]))
    return BatchPlan(tuple(jobs), root)


def _inside_output(path: Path, top: Path) -> bool:
    """Whether ``path`` lies in an output folder of an earlier run (an exported ``scene.mcap``)."""
    return any(part.endswith(OUTPUT_SUFFIX) for part in path.relative_to(top).parts[:-1])


def _configs_between(top: Path, folder: Path) -> tuple[Path, ...]:
    """The ``mvhmr.toml`` files of ``top`` and every folder below it down to ``folder``, root first."""
    folders = [top, *(top / Path(*folder.relative_to(top).parts[: k + 1])
                      for k in range(len(folder.relative_to(top).parts)))]
    return tuple(f / FOLDER_CONFIG for f in folders if (f / FOLDER_CONFIG).is_file())


def job_options(
    job: BatchJob, flags: Mapping[str, Any], config_file: str | Path | None = None
) -> ProcessOptions:
    """``job``'s settings: defaults ← ``config_file`` ← its folders' ``mvhmr.toml`` (nearest last) ←
    ``flags`` (those not None; ``out_dir`` is the job's own folder). Each file is checked alone first,
    so a bad key or value is refused naming its file."""
    layers = ([Path(config_file)] if config_file is not None else []) + list(job.configs)
    for layer in layers:
        load_options(job.path, {}, layer)  # its own errors, naming it
    given = {k: v for k, v in flags.items() if v is not None}
    return load_options(job.path, {**given, "out_dir": job.output}, layers)
