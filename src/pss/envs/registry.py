"""Task registry: every task PSS knows by name, and ``make_env``.

Tasks are also registered with Gymnasium (``gymnasium.make("robomimic-lift")``) when
``pss.envs`` is imported.
"""

from __future__ import annotations

import gymnasium as gym

from pss.data.normalization import Normalization
from pss.envs.base import TaskEnv, TaskSpec
from pss.errors import PSSError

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


def make_env(
    task: str,
    normalization: Normalization | None = None,
    end_on_success: bool = True,
    horizon: int | None = None,
    **kwargs,
) -> TaskEnv:
    """Build one task environment. ``normalization`` makes it speak normalized obs/actions."""
    spec = task_spec(task)
    if spec.suite == "robomimic":
        from pss.envs.robomimic import RoboMimicEnv

        return RoboMimicEnv(
            spec,
            normalization=normalization,
            end_on_success=end_on_success,
            horizon=horizon,
            **kwargs,
        )
    from pss.envs.fetch import FetchTaskEnv

    return FetchTaskEnv(
        spec, normalization=normalization, end_on_success=end_on_success, horizon=horizon, **kwargs
    )


def _entry(task: str):
    def make(**kw):
        return make_env(task, **kw)

    return make


def register_gymnasium() -> None:
    for name in TASKS:
        if name not in gym.registry:
            gym.register(id=name, entry_point=_entry(name), disable_env_checker=True)
