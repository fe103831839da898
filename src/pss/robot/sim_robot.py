"""A simulated robot that behaves like one in time, a simulated operator, and model latency.

:class:`SimRobot` drives any PSS task (Fetch pick-and-place, RoboMimic Lift, ...) through the
:class:`~pss.robot.interface.Robot` protocol: each chunk action is one waypoint of
``waypoint_s`` (200 ms), ``settle`` holds for ``settle_s`` (500 ms), and observations can be
dropped (the previous one comes back, stale, with the same sequence number) or delayed (their
time stamp lags). The task never ends an episode by itself: the operator labels it.

:class:`SimOperator` labels from the task's success signal and takes ``reset_s`` (with jitter)
to reset the scene; it can abort chosen episodes part-way.

:class:`LatencyModel` draws model latency (300 ms +/- jitter, with optional spikes); the faults a
drill injects into a policy (stall, death) are :class:`pss.remote.faults.PolicyFaults`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pss.data.normalization import Normalization
from pss.errors import PSSError
from pss.observation import copied
from pss.robot.clock import Clock
from pss.robot.interface import Observation, Outcome, RobotSpec
from pss.tasks import task_spec
from pss.utils.common import derive_seed


@dataclass(frozen=True)
class SimRobotConfig:
    waypoint_s: float = 0.2
    settle_s: float = 0.5
    obs_dropout: float = 0.0
    """Probability that an observation is dropped (the previous, stale one is returned)."""
    obs_delay_s: float = 0.0
    """How far an observation's time stamp lags behind the clock."""
    seed: int = 0
    workspace_radius_m: float = 0.3
    """The object has left the workspace (a failure the operator declares) once it is this far,
    horizontally, from where the reset put it ..."""
    drop_m: float = 0.1
    """... or this far below it (knocked off the table)."""


class SimRobot:
    """A PSS task behind the Robot protocol (normalized actions and observations)."""

    def __init__(
        self,
        task: str,
        normalization: Normalization,
        clock: Clock,
        cfg: SimRobotConfig = SimRobotConfig(),
        max_waypoints: int | None = None,
        env_options: dict | None = None,
    ) -> None:
        """``env_options``: ``make_env``'s camera keywords (the robot then observes its frame)."""
        from pss.envs.registry import make_env

        spec = task_spec(task)
        self.task = spec.name
        self.clock, self.cfg = clock, cfg
        # the robot never ends an episode itself: the operator labels it at the boundary
        self.env = make_env(
            spec.name,
            normalization=normalization,
            end_on_success=False,
            horizon=10**9,
            **(env_options or {}),
        )
        self.spec = RobotSpec(
            name=f"sim:{spec.name}",
            obs_dim=spec.obs_dim,
            action_dim=spec.action_dim,
            waypoint_s=cfg.waypoint_s,
            settle_s=cfg.settle_s,
            max_waypoints=max_waypoints or spec.horizon,
            # the task's features, and the camera's frame where the env renders one
            observation=self.env.unwrapped.observation_spec if env_options else spec.observation,
        )
        self.rng = np.random.default_rng(cfg.seed)
        self._moving = False
        self._state: np.ndarray | None = None
        self._last: Observation | None = None
        self._seq = 0
        self.success = False
        self.waypoints = 0
        self.dropped = 0
        self._object_start: np.ndarray | None = None

    # context manager: connect / disconnect
    def __enter__(self) -> SimRobot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.hold()
        self.env.close()

    def _measure(self, state: np.ndarray | dict) -> None:
        self._state = copied(state)
        self._seq += 1

    def state(self) -> dict[str, Any]:
        """What a session checkpoint keeps: the dropout stream and the measurement count."""
        return {"rng": self.rng.bit_generator.state, "seq": self._seq}

    def load_state(self, st: dict[str, Any]) -> None:
        self.rng.bit_generator.state = st["rng"]
        self._seq = int(st["seq"])

    def reset_scene(self, seed: int) -> None:
        """What the operator does: put the scene back (a new seeded episode)."""
        obs, _ = self.env.reset(seed=int(seed))
        self._last = None  # nothing measured before the reset can come back as "stale"
        self._moving = False
        self.success = False
        self.waypoints = 0
        self._object_start = self._object()
        self._measure(obs)

    def restore_scene(self, seed: int) -> None:
        """Put back the scene a finished :meth:`reset_scene` left, for a resumed session: the
        same state, its measurement already counted (the sequence number is restored)."""
        obs, _ = self.env.reset(seed=int(seed))
        self._last = None
        self._moving = False
        self.success = False
        self.waypoints = 0
        self._object_start = self._object()
        self._state = copied(obs)

    def _object(self) -> np.ndarray | None:
        env = getattr(self.env, "unwrapped", self.env)
        pos = env.object_position() if hasattr(env, "object_position") else None
        return None if pos is None else np.asarray(pos, np.float64)

    @property
    def failed(self) -> str | None:
        """Why the episode has failed for good, as an operator would see it (the object has left
        the workspace: pushed too far away or knocked off the table), or None."""
        if self._object_start is None:
            return None
        now = self._object()
        if now is None:
            return None
        d = now - self._object_start
        if float(np.hypot(d[0], d[1])) > self.cfg.workspace_radius_m:
            return f"the object left the workspace ({np.hypot(d[0], d[1]):.2f} m from its start)"
        if float(d[2]) < -self.cfg.drop_m:
            return f"the object fell {-d[2]:.2f} m (off the table)"
        return None

    def observe(self) -> Observation:
        if self._state is None:
            raise PSSError("the simulated robot has no state yet: reset the scene first")
        if self._last is not None and self.rng.random() < self.cfg.obs_dropout:
            self.dropped += 1
            return self._last  # dropped: the previous measurement again (same seq)
        self._last = Observation(
            copied(self._state), self.clock.now() - self.cfg.obs_delay_s, self._seq
        )
        return self._last

    def execute(self, waypoint: np.ndarray) -> np.ndarray:
        a = np.clip(
            np.asarray(waypoint, np.float64).reshape(-1),
            self.spec.action_low,
            self.spec.action_high,
        )
        if a.shape != (self.spec.action_dim,):
            raise PSSError(
                f"waypoint must have shape [{self.spec.action_dim}], got {list(np.shape(waypoint))}"
            )
        self._moving = True
        obs, _, _, _, info = self.env.step(a)
        self.clock.sleep(self.cfg.waypoint_s)
        self.success = bool(info["is_success"])
        self.waypoints += 1
        self._measure(obs)
        return a

    def hold(self) -> None:
        self._moving = False

    def is_stationary(self) -> bool:
        return not self._moving

    def settle(self) -> None:
        self.hold()
        self.clock.sleep(self.cfg.settle_s)
        if self._state is not None:
            self._measure(self._state)


@dataclass
class SimOperator:
    """Labels from the task's success signal and declares a failure once the object has left
    the workspace (``SimRobot.failed``); resets take ``reset_s`` +/- ``reset_jitter_s``."""

    clock: Clock
    reset_s: float = 15.0
    reset_jitter_s: float = 3.0
    abort: dict[int, int] = field(default_factory=dict)
    """Episode -> waypoint count after which the operator aborts that episode."""
    seed: int = 0

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    def label(self, robot, episode: int, waypoints: int) -> Outcome | None:
        """Abort (a drill), success (the task's signal), failure (the object has left the
        workspace: the episode cannot succeed any more), or go on."""
        if episode in self.abort and waypoints >= self.abort[episode]:
            return Outcome.ABORT
        if getattr(robot, "success", False):
            return Outcome.SUCCESS
        if getattr(robot, "failed", None):
            return Outcome.FAILURE
        return None

    def scene_seed(self, episode: int) -> int:
        return derive_seed(self.seed, "scene", episode)

    def reset(self, robot, episode: int) -> None:
        if not hasattr(robot, "reset_scene"):
            raise PSSError(
                f"the simulated operator resets the scene with robot.reset_scene(seed), which "
                f"'{type(robot).__name__}' lacks; use --operator console (a person resets it)"
            )
        dt = self.reset_s + self.rng.uniform(-self.reset_jitter_s, self.reset_jitter_s)
        self.clock.sleep(max(0.0, dt))
        robot.reset_scene(seed=self.scene_seed(episode))

    def restore(self, robot, episode: int) -> None:
        """Put back the scene a finished :meth:`reset` for ``episode`` left (a resumed session
        continues where the reset ended: no time passes, no draw is made)."""
        if hasattr(robot, "restore_scene"):
            robot.restore_scene(seed=self.scene_seed(episode))
        else:
            robot.reset_scene(seed=self.scene_seed(episode))

    def state(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state}

    def load_state(self, st: dict[str, Any]) -> None:
        self.rng.bit_generator.state = st["rng"]


@dataclass(frozen=True)
class LatencyModel:
    """Model latency: ``mean_s`` +/- uniform ``jitter_s``, and with probability ``spike_p`` a
    spike of ``spike_s`` (an inference spike beyond the chunk's length)."""

    mean_s: float = 0.3
    jitter_s: float = 0.05
    spike_p: float = 0.0
    spike_s: float = 2.0

    def sample(self, rng: np.random.Generator) -> float:
        if self.spike_p > 0 and rng.random() < self.spike_p:
            return self.spike_s
        return max(0.0, self.mean_s + rng.uniform(-self.jitter_s, self.jitter_s))
