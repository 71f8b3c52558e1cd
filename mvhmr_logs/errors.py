"""Errors meant for users: one line, naming the input, saying what to do.

The CLI prints ``str(error)`` of these without a traceback and exits non-zero.
Anything else reaching the CLI is a bug and keeps its traceback.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager


class MvhmrError(Exception):
    """Base of all user-facing errors."""

    exit_code = 2


class InputError(MvhmrError):
    """The recording or another input file is unusable (names the file/topic/offset)."""


class ModelFileError(MvhmrError):
    """A model, checkpoint or weight file is missing, malformed or fails its hash."""


class ConfigError(MvhmrError):
    """A flag or config-file value is invalid."""


class OutputError(MvhmrError):
    """An output file cannot be written (full disk, file-size limit, read-only folder)."""


@contextmanager
def writing_to(path: str | os.PathLike[str]) -> Iterator[None]:
    """Turn an ``OSError`` raised while writing ``path`` into one-line ``OutputError`` naming the
    path and the OS's reason (``[Errno 27] File too large``, ``No space left on device``)."""
    try:
        yield
    except OutputError:
        raise
    except OSError as exc:
        reason = f"[Errno {exc.errno}] {exc.strerror}" if exc.strerror else str(exc).strip()
        reason = reason.splitlines()[0] if reason else type(exc).__name__
        raise OutputError(f"cannot write {os.fspath(path)}: {reason}") from None
