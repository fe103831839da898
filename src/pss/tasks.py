"""The tasks PSS knows, as a simulator-free table (the bottom layer: data, generators and envs
all read a task's dimensions here without importing a simulator)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from pss.errors import PSSError


@dataclass(frozen=True)
class TaskSpec:
    """Static description of a task (what the registry and the README tables list)."""

    name: str
    obs_dim: int
    action_dim: int
    horizon: int
    """Episode length limit in low-level steps (truncation, not termination)."""
    suite: str
    """'robomimic' or 'fetch'."""
    sim_name: str
    """robosuite environment or Gymnasium-Robotics id."""
    extra: str
    """Name of the pip extra that provides the simulator."""
    default_arch: str = "lift"
    description: str = ""
    demo_mean_length: float | None = None
    """Mean length of the RoboMimic MH demonstrations (docs/tasks.md), when there is one."""
    kwargs: dict[str, Any] = field(default_factory=dict)


TASKS: dict[str, TaskSpec] = {
    "robomimic-lift": TaskSpec(
        "robomimic-lift",
        19,
        7,
        300,
        "robomimic",
        "Lift",
        "robomimic",
        "lift",
        "Panda lifts a cube (RoboMimic Lift)",
        demo_mean_length=104,
    ),
    "robomimic-can": TaskSpec(
        "robomimic-can",
        23,
        7,
        300,
        "robomimic",
        "PickPlaceCan",
        "robomimic",
        "can",
        "Panda places a can in its bin (RoboMimic Can)",
        demo_mean_length=209,
    ),
    "robomimic-square": TaskSpec(
        "robomimic-square",
        23,
        7,
        400,
        "robomimic",
        "NutAssemblySquare",
        "robomimic",
        "square",
        "Panda fits a square nut on its peg (RoboMimic Square)",
        demo_mean_length=269,
    ),
    "fetch-pick-place": TaskSpec(
        "fetch-pick-place",
        28,
        4,
        50,
        "fetch",
        "FetchPickAndPlace-v4",
        "fetch",
        "small",
        "Fetch picks a block and places it at a goal, on the table or in the air",
    ),
    "fetch-push": TaskSpec(
        "fetch-push",
        28,
        4,
        50,
        "fetch",
        "FetchPush-v4",
        "fetch",
        "small",
        "Fetch pushes a block to a goal on the table",
    ),
}
ALIASES = {
    "lift": "robomimic-lift",
    "can": "robomimic-can",
    "square": "robomimic-square",
    "pick-place": "fetch-pick-place",
    "push": "fetch-push",
}


def task_spec(name: str) -> TaskSpec:
    """The :class:`TaskSpec` of ``name`` (short aliases ``lift``, ``can``, ``square`` accepted)."""
    key = ALIASES.get(name, name)
    if key not in TASKS:
        raise PSSError(f"unknown task '{name}'; known tasks: {', '.join(TASKS)}")
    return TASKS[key]
