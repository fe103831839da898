"""Built-in frozen bases shipped inside the package (``pss/assets/bases``).

``<task>_<family>.pt`` in PSS's checkpoint format (chunks of H = 4, what the simulated runs and
the campaign use), and ``<task>_<family>_h<H>.pt`` for a longer chunk (the robot runtime's
default where one ships: its training blocks are 5 waypoints, and asynchronous deployment needs
chunks that outlast a query's latency); ``make bases`` regenerates them.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from pss.errors import PSSError


def bases_dir() -> Path:
    return Path(str(resources.files("pss") / "assets" / "bases"))


ROBOT_HORIZON = 8
"""Chunk length of the robot runtime's default base."""


ROBOT_FAMILY = {"fetch-pick-place": "flow"}
"""The family of a task's robot default base, where it is not diffusion: the shipped long-chunk
base that works (Fetch pick-and-place flow, H = 8: 0.85 [0.79, 0.89] open loop over 200
episodes, Wilson; its diffusion sibling, docs/bases.md)."""


def robot_family(task: str) -> str:
    """The family ``pss robot train`` / ``deploy`` use for ``task`` without ``--family``."""
    return ROBOT_FAMILY.get(task, "diffusion")


def robot_base(task: str, family: str = "diffusion") -> Path:
    """The base ``pss robot train`` / ``deploy`` use without ``--checkpoint``: the shipped
    long-chunk base of ``task`` (H = 8) where there is one, else the task's standard base."""
    long = bases_dir() / f"{task}_{family}_h{ROBOT_HORIZON}.pt"
    return long if long.is_file() else builtin_checkpoint(task, family)


def builtin_checkpoint(
    task: str, family: str = "diffusion", visual: bool = False, horizon: int | None = None
) -> Path:
    """Path of the shipped base for ``task`` and ``family`` (``visual``: the one that reads a
    camera frame and the robot's proprioception, ``<task>_<family>_visual.pt``; ``horizon``: a
    long-chunk base, ``<task>_<family>_h<H>.pt``); a clear error when there is none."""
    if horizon is not None:
        path = bases_dir() / f"{task}_{family}_h{horizon}.pt"
        if visual or not path.is_file():
            have = sorted(p.stem for p in bases_dir().glob(f"{task}_*_h*.pt"))
            raise PSSError(
                f"field 'base_horizon': no built-in {family} base with chunks of {horizon} for "
                f"task '{task}' (shipped long-chunk bases: {have or 'none'}); pass --checkpoint"
            )
        return path
    path = bases_dir() / f"{task}_{family}{'_visual' if visual else ''}.pt"
    if not path.is_file():
        have = sorted(p.stem for p in bases_dir().glob("*.pt") if "_h" not in p.stem)
        raise PSSError(
            f"no built-in {family}{' visual' if visual else ''} base for task '{task}' "
            f"(shipped: {have or 'none'}); pass --checkpoint, or build one with `make bases`"
        )
    return path
