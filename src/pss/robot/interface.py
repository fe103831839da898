"""The three small protocols a hardware setup implements: :class:`Robot`, :class:`Operator` and
(in ``clock.py``) :class:`~pss.robot.clock.Clock`. The simulated robot and operator implement the
same protocols and are what the tests drive (docs/design.md).

Units: actions and observations are *normalized* (the frozen generator's [-1, 1] space, DPPO's
convention); the robot adapter maps them to its own units and applies its safety limits, and
``execute`` returns the action actually sent after clipping (LeRobot's ``send_action``). Times
are seconds of the session's clock.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from pss.observation import ObservationSpec


class Outcome(enum.Enum):
    """How an episode ends; assigned only at the episode boundary (paper Sec. IV; docs/robot.md)."""

    SUCCESS = "success"
    FAILURE = "failure"
    ABORT = "abort"
    """The operator discards the episode: none of its transitions reach the replay."""


@dataclass(frozen=True)
class RobotSpec:
    """What is known of a robot while it is disconnected."""

    name: str
    obs_dim: int
    action_dim: int
    waypoint_s: float = 0.2
    """Duration of one chunk action (a waypoint) on the robot."""
    settle_s: float = 0.5
    """Wait after a training block before the next state is recorded."""
    action_low: float = -1.0
    action_high: float = 1.0
    """Normalized action limits the adapter clips to (its own safety limits come on top)."""
    max_waypoints: int = 300
    """Episode time limit in waypoints (a truncation, not a failure of the task)."""
    observation: ObservationSpec | None = None
    """Named features of the robot's observation; None: one flat ``"state"`` of ``obs_dim``
    (``obs_dim`` is always the width of the vector features)."""

    @property
    def observation_spec(self) -> ObservationSpec:
        return ObservationSpec.named_or_state(self.observation, self.obs_dim)


@dataclass(frozen=True)
class Observation:
    """A robot state: ``state [obs_dim]`` normalized (or, for a robot with named features, a dict
    following its ``RobotSpec.observation_spec``), the clock time it was measured at, and a
    sequence number that grows with every new measurement (a repeated number is a stale one)."""

    state: np.ndarray | dict[str, np.ndarray]
    time: float
    seq: int


def check_observation(spec: RobotSpec, ob: Observation) -> None:
    """One :class:`PSSError` line where a robot's observation does not follow its spec: a
    missing or unknown feature, or a frame or state of the wrong shape or dtype, named."""
    spec.observation_spec.as_dict(ob.state, batched=False, what=f"robot '{spec.name}' observation")


@runtime_checkable
class Robot(Protocol):
    """A robot arm driven by normalized waypoints. Connect with ``with robot:``."""

    spec: RobotSpec

    def __enter__(self) -> Robot: ...

    def __exit__(self, *exc: object) -> None: ...

    def observe(self) -> Observation:
        """The newest measured state (may be stale: check ``seq``)."""
        ...

    def execute(self, waypoint: np.ndarray) -> np.ndarray:
        """Move through one waypoint ``[action_dim]`` (takes ``spec.waypoint_s``); returns the
        action actually sent after clipping to the limits."""
        ...

    def hold(self) -> None:
        """Stop and hold the current pose (what every fault ends in)."""
        ...

    def is_stationary(self) -> bool:
        """True when the arm is not moving (a training query requires it)."""
        ...

    def settle(self) -> None:
        """Hold for ``spec.settle_s`` so the next state is measured at rest."""
        ...


@runtime_checkable
class Operator(Protocol):
    """The person (or a simulated one) who labels episodes and resets the scene."""

    def label(self, robot: Robot, episode: int, waypoints: int) -> Outcome | None:
        """After each executed block (``waypoints`` so far in ``episode``): an outcome to end
        the episode with, or ``None`` to go on. The time limit is the runtime's business."""
        ...

    def reset(self, robot: Robot, episode: int) -> None:
        """Reset the scene for ``episode``; returns when the operator signals it is done."""
        ...
