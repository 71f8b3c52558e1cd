"""The output folder of a run: made if missing, checked writable before any work is done."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from mvhmr_logs.errors import ConfigError, writing_to

PROBE = ".mvhmr-write-probe"


def prepare_output_dir(out: Path) -> None:
    """Make ``out`` (and its parents) and check a file can be written in it.

    Raises ``ConfigError`` when ``out`` names an existing file, and ``OutputError`` (one line, the
    path and the OS's reason) when the folder cannot be made or written (read-only, no space).
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"-o {out} is an existing file, not a folder; name a folder (made if missing)")
    with writing_to(out):
        out.mkdir(parents=True, exist_ok=True)
    probe = out / PROBE
    with writing_to(out):
        probe.write_bytes(b"")
        os.unlink(probe)


@contextmanager
def held_exclusively(lock_file: Path, busy: str) -> Iterator[None]:
    """Hold an exclusive lock on ``lock_file`` (made if missing) while the block runs; another process
    holding it is a ``ConfigError`` saying ``busy``."""
    import fcntl  # noqa: PLC0415 - POSIX only, like the rest of the run's file handling

    with writing_to(lock_file):
        handle = open(lock_file, "w")  # noqa: SIM115 - held for the block, closed below
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(busy) from None
        yield
