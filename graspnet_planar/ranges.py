"""Parsing of id ranges given on the command line (``0-99``, ``0,3,5-7``)."""

from __future__ import annotations

from graspnet_planar.errors import ConfigError

__all__ = ["format_id_ranges", "parse_id_ranges"]


def parse_id_ranges(text: str, *, what: str = "ids") -> list[int]:
    """Parse ``"0-3,7,10-12"`` into ``[0, 1, 2, 3, 7, 10, 11, 12]`` (inclusive ranges, sorted, unique).

    Raises
    ------
    ConfigError
        On an empty, negative, reversed or non-integer part, naming it.
    """
    out: set[int] = set()
    for part in text.replace(" ", "").split(","):
        if not part:
            raise ConfigError(f"{what}: empty item in {text!r}")
        lo, sep, hi = part.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise ConfigError(f"{what}: {part!r} is not an integer or an inclusive range like 0-99") from None
        if a < 0 or b < a:
            raise ConfigError(f"{what}: {part!r} is not a valid range (need 0 <= first <= last)")
        out.update(range(a, b + 1))
    return sorted(out)


def format_id_ranges(ids: list[int]) -> str:
    """Inverse of :func:`parse_id_ranges`: ``[0, 1, 2, 5]`` → ``"0-2,5"``."""
    ids = sorted(set(ids))
    parts: list[str] = []
    i = 0
    while i < len(ids):
        j = i
        while j + 1 < len(ids) and ids[j + 1] == ids[j] + 1:
            j += 1
        parts.append(str(ids[i]) if i == j else f"{ids[i]}-{ids[j]}")
        i = j + 1
    return ",".join(parts)
