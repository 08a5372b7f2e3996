"""The one TOML helper of the three configs (label pipeline, zoo recipes, benchmark server).

Reading a file, ``--set key=value`` overrides (values in TOML syntax), unknown keys with a
did-you-mean, and coercion of a value to its default's type: each config keeps its own schema
and range checks and calls these for the shared mechanics, so the three behave alike.
"""

from __future__ import annotations

import difflib
import os
import tomllib
from collections.abc import Sequence
from typing import Any

from graspnet_planar.errors import ConfigError

__all__ = ["coerce_value", "key_hint", "parse_override", "read_toml"]


def read_toml(path: str | os.PathLike[str], what: str = "config file") -> dict[str, Any]:
    """Parse a TOML file; a missing, unreadable or invalid file is a :class:`ConfigError` naming it.

    Parameters
    ----------
    path : path-like
    what : str
        What the file is, for the "not found" message (``"config file"``, ``"benchmark config"``).
    """
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: {what} not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML ({exc})") from exc
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the {what} ({exc})") from exc


def parse_override(item: str, example: str = "section.key=value") -> tuple[str, Any]:
    """``key=value`` → ``(key, value)``, the value parsed as TOML (a bare word stays a string)."""
    key, sep, raw = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {item!r}: expected key=value (e.g. {example})")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.strip(), value


def key_hint(
    key: str,
    known: Sequence[str],
    *,
    cutoff: float = 0.5,
    match_last_part: bool = False,
    list_known: bool = True,
) -> str:
    """The did-you-mean tail of an unknown-key message: ``"; did you mean 'x'?"``.

    Parameters
    ----------
    key : str
        The unknown key.
    known : sequence of str
        The valid keys.
    cutoff : float
        :func:`difflib.get_close_matches` similarity cut-off.
    match_last_part : bool
        Also match the last dotted part alone ("lr" finds "train.lr").
    list_known : bool
        With no close match, list the known keys instead of saying nothing.
    """
    close = difflib.get_close_matches(key, list(known), n=1, cutoff=cutoff)
    if not close and match_last_part:
        by_name = {k.rpartition(".")[2]: k for k in known}
        close = [by_name[c] for c in difflib.get_close_matches(key.rpartition(".")[2], list(by_name), n=1, cutoff=0.8)]
    if close:
        return f"; did you mean {close[0]!r}?"
    return f"; known keys: {', '.join(known)}" if list_known else ""


def coerce_value(value: Any, default: Any, key: str) -> Any:
    """``value`` as the type of ``default`` (int → float, list → tuple), or a :class:`ConfigError`.

    A ``None`` default accepts any TOML value (the consumer checks it).
    """
    if default is None:
        return value
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: expected true or false, got {value!r}")
    if isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: expected an integer, got {value!r}")
    if isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise ConfigError(f"{key}: expected a number, got {value!r}")
    if isinstance(default, str):
        if isinstance(value, str):
            return value
        raise ConfigError(f"{key}: expected a string, got {value!r}")
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        kinds = {type(v) for v in default}
        if kinds and kinds <= {int, float} and not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
        ):
            raise ConfigError(f"{key}: expected a list of numbers, got {value!r}")
        if kinds == {float}:
            return tuple(float(v) for v in value)
        return tuple(value)
    return value
