"""Reading pickled files without running their code: one allow-list for every pickle we read.

A pickle names the functions and classes it wants called (its "globals"); a
hostile file names ``os.system`` or ``builtins.eval``. Every pickle the project
reads — SMPL ``.pkl`` model files (``body/smpl.py``), the HMR-family
checkpoints (``backbones/checkpoint.py``), the keypoint table shipped with Anny
— goes through this module, and a global that is not on the loader's
allow-list is refused by name before anything is called:

- plain pickles (:func:`load_pickle`) through :class:`AllowListUnpickler`,
  whose ``find_class`` hands back only what the allow-list maps the name to
  (often a stand-in class that only stores its state);
- PyTorch files (:func:`load_torch`) through ``torch.load(weights_only=True)``
  (PyTorch's own allow-list of tensor rebuild functions) with only the stand-ins
  a loader names added to it.

Both raise :class:`~mvhmr_logs.errors.ModelFileError` with one line that names
the file and the refused global.
"""

from __future__ import annotations

import _compat_pickle
import pickle
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any, BinaryIO

from mvhmr_logs.errors import ModelFileError


def _numpy_globals() -> dict[str, Any]:
    """The names numpy arrays, dtypes and scalars pickle under (numpy 1 and 2 module paths)."""
    import numpy as np

    core = getattr(np, "_core", None) or np.core
    out: dict[str, Any] = {"numpy.ndarray": np.ndarray, "numpy.dtype": np.dtype}
    for prefix in ("numpy.core", "numpy._core"):
        out[f"{prefix}.multiarray._reconstruct"] = core.multiarray._reconstruct
        out[f"{prefix}.multiarray.scalar"] = core.multiarray.scalar
        out[f"{prefix}.numeric._frombuffer"] = core.numeric._frombuffer
    return out


def _builtin_globals() -> dict[str, Any]:
    """Constructors of plain values (no attribute access, no imports, no calls of arguments)."""
    import _codecs
    import collections
    import copyreg

    out: dict[str, Any] = {"_codecs.encode": _codecs.encode,
                           "collections.OrderedDict": collections.OrderedDict}
    for name, value in (("object", object), ("set", set), ("frozenset", frozenset),
                        ("complex", complex), ("slice", slice), ("bytearray", bytearray)):
        out[f"builtins.{name}"] = value
    # Python 2 pickles of objects: _reconstructor(cls, base, state); cls and base come through this
    # allow-list too, so it can only build what the list already admits
    out["copyreg._reconstructor"] = copyreg._reconstructor
    return out


def plain_globals() -> dict[str, Any]:
    """The allow-list every loader starts from: numpy arrays and plain Python values."""
    return {**_builtin_globals(), **_numpy_globals()}


class RefusedGlobal(pickle.UnpicklingError):
    """A pickle named a global outside the allow-list; ``name`` is ``module.qualname``."""

    def __init__(self, name: str) -> None:
        super().__init__(f"{name} is not on the allow-list")
        self.name = name


class AllowListUnpickler(pickle.Unpickler):
    """``pickle.Unpickler`` that resolves a global only through ``allowed``.

    ``allowed`` maps ``"module.name"`` to the object handed back; a key
    ``"package.*"`` admits every name under ``package`` (for stand-ins of a
    library that is not installed, e.g. chumpy). Anything else raises
    :class:`RefusedGlobal` naming it, before it is imported or called.
    """

    def __init__(self, file: BinaryIO, allowed: Mapping[str, Any], **kwargs: Any) -> None:
        super().__init__(file, **kwargs)
        self._allowed = dict(allowed)

    def find_class(self, module: str, name: str) -> Any:
        # Python 2 names (__builtin__, copy_reg) as Python 3 knows them, as pickle itself maps them
        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        module = _compat_pickle.IMPORT_MAPPING.get(module, module)
        full = f"{module}.{name}"
        if full in self._allowed:
            return self._allowed[full]
        parts = module.split(".")
        for i in range(len(parts), 0, -1):
            wildcard = ".".join(parts[:i]) + ".*"
            if wildcard in self._allowed:
                return self._allowed[wildcard]
        raise RefusedGlobal(full)

    def persistent_load(self, pid: Any) -> Any:
        raise pickle.UnpicklingError("persistent ids are not allowed")


def refusal(what: str, path: str | Path, name: str) -> ModelFileError:
    """The one-line error for a file that pickles ``name``, which its loader does not allow."""
    return ModelFileError(f"{what} {path} was refused: it pickles {name}, which is not on the "
                          "allow-list of what this file may hold (a model file must not run code)")


def load_pickle(path: str | Path, what: str, allowed: Mapping[str, Any], encoding: str = "latin1") -> Any:
    """Unpickle ``path`` admitting only the globals in ``allowed`` (see :class:`AllowListUnpickler`).

    ``what`` names the file in errors (e.g. ``"SMPL model file"``). Raises
    ``ModelFileError`` (one line) when a refused global is named, and lets the
    other unpickling errors through for the caller to word.
    """
    with open(path, "rb") as fh:
        try:
            return AllowListUnpickler(fh, allowed, encoding=encoding).load()
        except RefusedGlobal as exc:
            raise refusal(what, path, exc.name) from None


def load_torch(path: str | Path, what: str, stand_ins: Mapping[str, Any] | None = None) -> Any:
    """``torch.load`` of ``path`` on the CPU through PyTorch's weights-only unpickler, with only
    ``stand_ins`` (``"module.name"`` → object) added to its allow-list.

    Raises ``ModelFileError``: the refusal (naming the global) or "not a readable PyTorch file".
    """
    import torch

    extra = [(obj, name) for name, obj in (stand_ins or {}).items()]
    try:
        with torch.serialization.safe_globals(extra):
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        name = _torch_refused_name(exc)
        if name is not None:
            raise refusal(what, path, name) from None
        raise ModelFileError(f"{what} {path} was refused by the weights-only unpickler: "
                             f"{_first_line(exc)}") from None
    except (RuntimeError, EOFError, OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ModelFileError(f"{what} {path} is not a readable PyTorch file: {_first_line(exc)}") from None


def _torch_refused_name(exc: BaseException) -> str | None:
    """The global PyTorch's weights-only unpickler refused, or None when it refused something else."""
    found = re.search(r"GLOBAL ([\w.]+) (?:was not an allowed global|whose module)", str(exc)) or re.search(
        r"Unsupported (?:global: GLOBAL|class) ([\w.]+)", str(exc))
    if not found:
        return None
    module, _, name = found.group(1).rpartition(".")
    module = _compat_pickle.IMPORT_MAPPING.get(module or "builtins", module or "builtins")
    return f"{module}.{name}"


def _first_line(exc: BaseException) -> str:
    """The reason in one line, without PyTorch's advice around it (which suggests weights_only=False)."""
    text = str(exc).strip()
    if "WeightsUnpickler error:" in text:
        text = text.split("WeightsUnpickler error:", 1)[1].strip()
    skip = ("Weights only load failed", "Check the documentation", "Please file an issue")
    lines = [line.strip() for line in text.splitlines() if line.strip() and not line.startswith(skip)]
    return lines[0][:200] if lines else type(exc).__name__
