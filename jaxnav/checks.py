"""One error format for every bad configuration value (the developer guide: a wrong value gets an
error that names the field and the allowed values). Imports nothing from jaxnav, so every layer
(backends, algos, run) can use it."""
from __future__ import annotations

from typing import Any, Callable


def fail_unless(ok: bool, message: str) -> None:
    """Raise ``ValueError(message)`` unless ``ok`` (for rules that tie several fields together)."""
    if not ok:
        raise ValueError(message)


def require(ok: bool, name: str, value: Any, allowed: str) -> None:
    """Raise ``ValueError("{name}={value!r}: allowed values are {allowed}")`` unless ``ok``."""
    if not ok:
        raise ValueError(f"{name}={value!r}: allowed values are {allowed}")


def checker(obj: Any, prefix: str = "") -> Callable[[bool, str, str], None]:
    """``need(ok, field, allowed)`` bound to ``obj``: it reports ``{prefix}{field}=<obj.field>``."""

    def need(ok: bool, field: str, allowed: str) -> None:
        require(ok, f"{prefix}{field}", getattr(obj, field), allowed)

    return need


def require_option(config: Any, ok: bool, field: str, allowed: str) -> None:
    """``require`` for a command-line option: reports ``--field-name=<config.field>``."""
    require(ok, f"--{field.replace('_', '-')}", getattr(config, field), allowed)
