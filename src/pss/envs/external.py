"""Your own environment as a PSS task: a Gymnasium id (``--task gym:ENV_ID``) or a callable
that builds a Gymnasium env (``--task my_pkg.envs:make_env``).

The task's spec is read from the env itself, once, when the name is first looked up:

- the observation spec from its observation space: a 1-D ``Box`` is the flat ``"state"``; a
  ``Dict`` of 1-D ``Box`` es gives one vector feature per key, in the space's order (Gymnasium
  sorts a plain dict's keys; pass an ``OrderedDict`` to keep yours); a ``uint8`` ``[H, W, C]``
  ``Box`` is an image feature;
- the action width from its 1-D ``Box`` action space;
- the episode limit from ``env.spec.max_episode_steps`` (a factory may instead set a
  ``horizon`` attribute on the env).

Success is the env's ``info["is_success"]`` (the Gymnasium-Robotics convention); an episode
also ends when the env itself terminates or truncates. The chunk horizon is the base's: a
``pss train --task gym:ENV_ID --checkpoint CK`` runs the base's chunks of H actions.

Suites of tasks can also register themselves (``pss.tasks.register_task``, called from an
entry point in the ``pss.tasks`` group; docs/design.md, "Your env, your base").
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from pss.envs.base import TaskEnv
from pss.errors import PSSError
from pss.observation import Feature, ObservationSpec
from pss.tasks import TaskSpec
from pss.utils.imports import import_attribute

GYM_PREFIX = "gym:"


def is_external(name: str) -> bool:
    """Whether ``name`` names an env of your own (``gym:ENV_ID`` or ``module:factory``)."""
    return name.startswith(GYM_PREFIX) or (name.count(":") == 1 and all(name.split(":")))


def build(name: str, **kwargs: Any) -> gym.Env:
    """The Gymnasium env ``name`` stands for (``kwargs`` go to ``gym.make`` or the factory)."""
    if name.startswith(GYM_PREFIX):
        env_id = name[len(GYM_PREFIX) :]
        try:
            return gym.make(env_id, **kwargs)
        except gym.error.Error as e:
            raise PSSError(f"task '{name}': Gymnasium cannot make '{env_id}' ({e})") from None
    return _factory(name)(**kwargs)


def _factory(name: str) -> Callable[..., gym.Env]:
    module, attr = name.split(":")
    # imported as `python -c` would: from the installed packages or the current folder
    if "" not in sys.path and os.getcwd() not in sys.path:
        sys.path.append(os.getcwd())
    fn = import_attribute(module, attr, f"task '{name}'")
    if not callable(fn):
        raise PSSError(f"task '{name}': module '{module}' has no callable '{attr}'")
    return fn


def observation_spec_of_space(space: gym.Space, name: str) -> ObservationSpec:
    """The observation spec a Gymnasium observation space declares (module docstring)."""

    def feature(key: str, s: gym.Space) -> Feature:
        if isinstance(s, gym.spaces.Box) and len(s.shape) == 1:
            return Feature((int(s.shape[0]),))
        if isinstance(s, gym.spaces.Box) and len(s.shape) == 3 and s.dtype == np.uint8:
            return Feature(tuple(int(n) for n in s.shape), "uint8", "image")
        raise PSSError(
            f"task '{name}': observation '{key}' must be a 1-D Box or a uint8 [H, W, C] Box, "
            f"got {s}"
        )

    if isinstance(space, gym.spaces.Dict):
        return ObservationSpec({k: feature(k, s) for k, s in space.spaces.items()})
    return ObservationSpec({"state": feature("state", space)})


def resolve(name: str) -> TaskSpec | None:
    """The :class:`TaskSpec` of an env of your own, read from one instance of it (closed at
    once); None for a name that is not ``gym:ENV_ID`` or ``module:factory``."""
    if not is_external(name):
        return None
    env = build(name)
    try:
        spec = observation_spec_of_space(env.observation_space, name)
        act = env.action_space
        if not isinstance(act, gym.spaces.Box) or len(act.shape) != 1:
            raise PSSError(f"task '{name}': the action space must be a 1-D Box, got {act}")
        horizon = getattr(env, "horizon", None) or (env.spec and env.spec.max_episode_steps)
        if not horizon:
            raise PSSError(
                f"task '{name}': the env states no episode limit; register it with "
                "max_episode_steps or set a `horizon` attribute"
            )
    finally:
        env.close()
    return TaskSpec(
        name,
        spec.vector_dim,
        int(act.shape[0]),
        int(horizon),
        "external",
        name,
        "",
        description=f"your env {name}",
        factory=name,
        observation=None if spec.is_state else spec,
    )


class ExternalTaskEnv(TaskEnv):
    """Your Gymnasium env behind PSS's task interface (normalized observations and actions,
    ``info["is_success"]``, the task's time limit)."""

    def __init__(self, spec: TaskSpec, **kw: Any) -> None:
        env_kwargs = kw.pop("env_kwargs", {})
        super().__init__(spec, **kw)
        if self.observation_spec.image_features:
            raise PSSError(
                f"task '{spec.name}' has image features ({', '.join(self.observation_spec.image_features)}); "
                "PSS has no image encoder yet (vector features only)"
            )
        self._env = build(spec.factory or spec.name, **env_kwargs)
        act = self._env.action_space  # your env's own limits, not the built-in suites' [-1, 1]
        self.raw_action_bounds = (
            np.asarray(act.low, np.float64),
            np.asarray(act.high, np.float64),
        )
        self._inner_term = self._inner_trunc = False

    def _flat(self, o: Any) -> np.ndarray:
        if isinstance(o, dict):
            return np.concatenate(
                [np.asarray(o[n], np.float64).reshape(-1) for n in self.observation_spec]
            )
        return np.asarray(o, np.float64).reshape(-1)

    def _reset_raw(self, seed: int | None) -> np.ndarray:
        o, _ = self._env.reset(seed=seed)
        self._inner_term = self._inner_trunc = False
        return self._flat(o)

    def _step_raw(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        o, _, term, trunc, info = self._env.step(action.astype(np.float32))
        self._inner_term, self._inner_trunc = bool(term), bool(trunc)
        return self._flat(o), bool(float(info.get("is_success", 0.0)) > 0.5)

    def step(self, action):
        obs, r, terminated, truncated, info = super().step(action)
        # the env ended its episode itself: its termination is a terminal (no bootstrap), its
        # own time limit a truncation, as Gymnasium means them
        terminated = terminated or self._inner_term
        truncated = (truncated or self._inner_trunc) and not terminated
        return obs, r, terminated, truncated, info

    def close(self) -> None:
        self._env.close()
        super().close()
