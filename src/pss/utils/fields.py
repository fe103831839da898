"""The *operational* marker on configuration dataclasses, and the comparison that honours it.

An operational field changes how a run is carried out (where it runs, how fast, what it prints,
how long it waits), never what it learns. A resumed run may change it and a reused run need not
match it; every other field is part of what the run computes, and a difference is refused. One
marker serves ``pss train``, ``pss sweep`` and ``pss robot train``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

OPERATIONAL = "pss_operational"


def operational(default: Any) -> Any:
    """A dataclass field that does not change what is learned (see the module docstring)."""
    return dataclasses.field(default=default, metadata={OPERATIONAL: True})


def operational_fields(cls: type) -> frozenset[str]:
    """Names of ``cls``'s fields marked with :func:`operational`."""
    return frozenset(f.name for f in dataclasses.fields(cls) if f.metadata.get(OPERATIONAL))


def differing_fields(
    a: dict[str, Any], b: dict[str, Any], cls: type, also_free: frozenset[str] = frozenset()
) -> list[str]:
    """Names of the fields of ``cls`` (JSON records ``a`` and ``b`` of it) whose values differ,
    operational fields and ``also_free`` left out; a nested dataclass field is compared field by
    field (``sac.batch_size``). A field missing from a record compares as missing."""
    free = operational_fields(cls) | also_free
    out: list[str] = []
    defaults = cls()
    for f in dataclasses.fields(cls):
        if f.name in free:
            continue
        x, y = a.get(f.name), b.get(f.name)
        sub = getattr(defaults, f.name)
        if dataclasses.is_dataclass(sub) and isinstance(x, dict) and isinstance(y, dict):
            out += [f"{f.name}.{n}" for n in differing_fields(x, y, type(sub))]
        elif x != y:
            out.append(f.name)
    unknown = sorted((set(a) | set(b)) - {f.name for f in dataclasses.fields(cls)})
    out += [n for n in unknown if a.get(n) != b.get(n)]
    return out
