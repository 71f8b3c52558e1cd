"""Command-line flags made from a settings dataclass's fields (typer reads them as declared options).

``with_setting_flags(ProcessOptions)`` decorates a typer command: the command's signature gets one
option per setting that has a flag (help text and default from the field), every one defaulting to
None so that only the flags given override the config file, and the command receives them as one
``flags`` dict (field name → value, None where not given), ready for ``load_options``.
"""

from __future__ import annotations

import inspect
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from mvhmr_logs.settings.fields import settings_of, value_type

_ON_THE_COMMAND_LINE = {Path: str, tuple: str}  # paths as given; camera lists comma-separated


def flag_parameters(cls: type) -> list[inspect.Parameter]:
    """One keyword parameter (``typer.Option``) per setting of ``cls`` that has a flag, in field order."""
    params = []
    for name, meta in settings_of(cls).items():
        if not meta.flag:
            continue
        kind, _ = value_type(cls, name)
        default = cls.__dataclass_fields__[name].default
        option = typer.Option(None, *meta.flag, help=help_text(meta.help, default), show_default=False)
        annotation = str if meta.words else _ON_THE_COMMAND_LINE.get(kind, kind)
        params.append(inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=option,
                                        annotation=annotation))
    return params


def with_setting_flags(cls: type, after: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Decorate a command whose last parameter is ``flags``: its own parameters up to ``after``, then
    ``cls``'s flags, then the rest of its own; it is called with ``flags`` = the settings' values."""

    def decorate(command: Callable[..., Any]) -> Callable[..., Any]:
        own = [p for p in inspect.signature(command).parameters.values() if p.name != "flags"]
        cut = [p.name for p in own].index(after) + 1
        generated = flag_parameters(cls)
        names = [p.name for p in generated]
        hints = typing.get_type_hints(command)

        def run(**values: Any) -> Any:
            flags = {name: values.pop(name) for name in names}
            return command(**values, flags=flags)

        params = [p.replace(annotation=hints[p.name]) for p in own[:cut]]
        params += generated + [
            p.replace(kind=inspect.Parameter.KEYWORD_ONLY, annotation=hints[p.name]) for p in own[cut:]
        ]
        run.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
        run.__annotations__ = {p.name: p.annotation for p in params}
        run.__name__, run.__doc__, run.__module__ = command.__name__, command.__doc__, command.__module__
        return run

    return decorate


def help_text(help: str, default: Any) -> str:
    """``help`` with the setting's default (a setting whose default is None says its own)."""
    if default is None:
        return help
    shown = str(default).lower() if isinstance(default, bool) else str(default)
    return f"{help.removesuffix('.')} (default: {shown})."
