"""Task registry: ``make_env`` for every task PSS knows by name (the simulator-free table of
tasks lives in :mod:`pss.tasks`).

Tasks are also registered with Gymnasium (``gymnasium.make("robomimic-lift")``) when
``pss.envs`` is imported.
"""

from __future__ import annotations

import gymnasium as gym

from pss.data.normalization import Normalization
from pss.envs.base import TaskEnv
from pss.tasks import ALIASES, TASKS, TaskSpec, add_resolver, task_spec

__all__ = ["ALIASES", "TASKS", "TaskSpec", "make_env", "register_gymnasium", "task_spec"]


def make_env(
    task: str,
    normalization: Normalization | None = None,
    end_on_success: bool = True,
    horizon: int | None = None,
    **kwargs,
) -> TaskEnv:
    """Build one task environment. ``normalization`` makes it speak normalized obs/actions."""
    spec = task_spec(task)
    if spec.factory is not None:
        from pss.envs.external import ExternalTaskEnv

        return ExternalTaskEnv(
            spec,
            normalization=normalization,
            end_on_success=end_on_success,
            horizon=horizon,
            **kwargs,
        )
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


def _resolve_external(name: str) -> TaskSpec | None:
    from pss.envs.external import resolve

    return resolve(name)


add_resolver(_resolve_external)


def register_gymnasium() -> None:
    for name in TASKS:
        if name not in gym.registry:
            gym.register(id=name, entry_point=_entry(name), disable_env_checker=True)
