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
    for f in dataclasses.fields(cls):
        if f.name in free:
            continue
        x, y = a.get(f.name), b.get(f.name)
        # a nested config is a field whose default is made by its dataclass (cls itself may have
        # required fields, so it is never instantiated here)
        factory = f.default_factory
        sub = factory() if factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(sub) and isinstance(x, dict) and isinstance(y, dict):
            out += [f"{f.name}.{n}" for n in differing_fields(x, y, type(sub))]
        elif x != y:
            out.append(f.name)
    unknown = sorted((set(a) | set(b)) - {f.name for f in dataclasses.fields(cls)})
    out += [n for n in unknown if a.get(n) != b.get(n)]
    return out


# ---------------------------------------------------------------------------------- ranges
@dataclasses.dataclass(frozen=True)
class Range:
    """The values a numeric option accepts, stated in its ``--help`` and checked when the
    command line is parsed (:func:`check_ranges`): ``ge``/``gt`` below, ``le``/``lt`` above."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None

    def ok(self, v: Any) -> bool:
        import math

        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            return False  # NaN and inf fit no stated range
        return not (
            (self.ge is not None and v < self.ge)
            or (self.gt is not None and v <= self.gt)
            or (self.le is not None and v > self.le)
            or (self.lt is not None and v >= self.lt)
        )

    def text(self) -> str:
        def n(x: float) -> str:
            return f"{x:g}"

        lo = (
            f"[{n(self.ge)}"
            if self.ge is not None
            else f"({n(self.gt)}"
            if self.gt is not None
            else None
        )
        hi = (
            f"{n(self.le)}]"
            if self.le is not None
            else f"{n(self.lt)})"
            if self.lt is not None
            else None
        )
        if lo and hi:
            return f"in {lo}, {hi}"
        if lo:
            return f">= {n(self.ge)}" if self.ge is not None else f"> {n(self.gt)}"  # type: ignore[arg-type]
        if hi:
            return f"<= {n(self.le)}" if self.le is not None else f"< {n(self.lt)}"  # type: ignore[arg-type]
        return "any number"

    def outside(self) -> list[float]:
        """Values just outside the range, one per stated side (what the generated bad-input
        catalogue feeds): ``ge - 1`` or ``gt`` below, ``le + 1`` or ``lt`` above."""
        out: list[float] = []
        if self.ge is not None:
            out.append(self.ge - 1)
        elif self.gt is not None:
            out.append(self.gt)
        if self.le is not None:
            out.append(self.le + 1)
        elif self.lt is not None:
            out.append(self.lt)
        return out


def ranged(tp: Any, **bounds: float) -> Any:
    """``Annotated[tp, Range(**bounds), ...]``: the range shown beside the default in ``--help``
    and checked at parse time (``Annotated[int, Range(ge=1)]`` is "an integer >= 1")."""
    from typing import Annotated

    import tyro

    r = Range(**bounds)

    def hint(default: str) -> str:  # tyro passes the default as text
        return f"(default: {default}; accepts {r.text()})"

    return Annotated[tp, r, tyro.conf.arg(help_behavior_hint=hint)]


def _range_of(tp: Any) -> Range | None:
    import types
    import typing

    origin = typing.get_origin(tp)
    if origin is typing.Annotated:
        for m in tp.__metadata__:
            if isinstance(m, Range):
                return m
        return _range_of(typing.get_args(tp)[0])
    if origin in (typing.Union, types.UnionType, tuple, list):
        for a in typing.get_args(tp):
            r = _range_of(a)
            if r is not None:
                return r
    return None


def ranges(cls: type, prefix: str = "") -> dict[str, Range]:
    """``{field path: Range}`` of a config dataclass and its nested dataclasses (``sac.tau``)."""
    import typing

    hints = typing.get_type_hints(cls, include_extras=True)
    out: dict[str, Range] = {}
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        base = typing.get_args(t)[0] if typing.get_origin(t) is typing.Annotated else t
        if isinstance(base, type) and dataclasses.is_dataclass(base):
            out.update(ranges(base, f"{prefix}{f.name}."))
            continue
        r = _range_of(t)
        if r is not None:
            out[prefix + f.name] = r
    return out


def check_ranges(cfg: Any) -> None:
    """One :class:`~pss.errors.PSSError` line for the first field of ``cfg`` (a config dataclass,
    nested ones included) outside its stated range; unset (None) optional fields pass, and a
    tuple's every element is checked."""
    from pss.errors import PSSError

    if not dataclasses.is_dataclass(cfg):
        return
    for path, r in ranges(type(cfg)).items():
        v: Any = cfg
        for part in path.split("."):
            v = getattr(v, part)
        values = v if isinstance(v, (tuple, list)) else (v,)
        for x in values:
            if x is not None and not r.ok(x):
                raise PSSError(f"field '{path}' must be {r.text()}, got {v!r}")
