"""Envs of a user's own, as ``--task tests.user_envs:...`` names them (pss.envs.external).

``fetch_named`` is Gymnasium-Robotics' FetchPickAndPlace with its goal dict cut to the two parts
PSS's ``fetch-pick-place`` reads, ``observation`` then ``desired_goal`` (an OrderedDict keeps
that order), so the built-in Fetch base steers it and its runs must equal the built-in task's.
``no_limit`` states no episode limit and ``bad_action`` a discrete action space (refused)."""

from __future__ import annotations

from collections import OrderedDict

import gymnasium as gym


def _fetch(**kw) -> gym.Env:
    from pss.utils.quiet import quiet_import

    with quiet_import():  # gymnasium-robotics prints a notice about Adroit versions
        import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    return gym.make("FetchPickAndPlace-v4", **kw)


class _Named(gym.ObservationWrapper):
    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        sp = env.observation_space
        self.observation_space = gym.spaces.Dict(
            OrderedDict(observation=sp["observation"], desired_goal=sp["desired_goal"])
        )

    def observation(self, o):
        return OrderedDict(observation=o["observation"], desired_goal=o["desired_goal"])


def fetch_named(**kw) -> gym.Env:
    return _Named(_fetch(max_episode_steps=50, **kw))


def no_limit(**kw) -> gym.Env:
    return _Named(_fetch(**kw).unwrapped)


class _Discrete(gym.Wrapper):
    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.action_space = gym.spaces.Discrete(3)


def bad_action(**kw) -> gym.Env:
    return _Discrete(fetch_named(**kw))


def register_suite() -> None:
    """A task suite's registration callable, as an entry point of the ``pss.tasks`` group
    names it: one task of its own, built by ``fetch_named``."""
    from pss.observation import ObservationSpec
    from pss.tasks import TaskSpec, register_task

    register_task(
        TaskSpec(
            "my-fetch",
            28,
            4,
            50,
            "external",
            "my-fetch",
            "",
            description="a suite's own Fetch",
            factory="tests.user_envs:fetch_named",
            observation=ObservationSpec.vectors(observation=25, desired_goal=3),
        )
    )


class _EndsAt(gym.Wrapper):
    def __init__(self, env: gym.Env, at: int) -> None:
        super().__init__(env)
        self.at, self.t = at, 0

    def reset(self, **kw):
        self.t = 0
        return self.env.reset(**kw)

    def step(self, action):
        o, r, term, trunc, info = self.env.step(action)
        self.t += 1
        return o, r, term or self.t >= self.at, trunc, info


def ends_at_3(**kw) -> gym.Env:
    """fetch_named whose episodes terminate at their third step (a failure the env declares)."""
    return _EndsAt(fetch_named(**kw), 3)
