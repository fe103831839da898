"""Robot adapters for the plug-in tests (``--robot tests.plugins:...``).

``SomeRobot`` is what a user's adapter looks like: built from its JSON config, the session's
clock and the base's normalization, it implements the Robot protocol -- here over the simulated
Fetch arm, with the safety limit of its config (``max_step``, in normalized units) applied in
``execute``, which returns the action actually sent."""

from __future__ import annotations

import numpy as np

from pss.robot.interface import Observation, RobotSpec
from pss.robot.sim_robot import SimRobot, SimRobotConfig


class SomeRobot:
    ENV_OPTIONS: dict | None = None
    """``make_env``'s keywords for the simulated arm (a camera, say)."""
    NAME = "some"

    def __init__(self, config: dict, *, clock, normalization) -> None:
        self.max_step = float(config.get("max_step", 1.0))
        self._sim = SimRobot(
            config.get("task", "fetch-pick-place"),
            normalization,
            clock,
            SimRobotConfig(waypoint_s=config.get("waypoint_s", 0.2), seed=config.get("seed", 0)),
            config.get("max_waypoints"),
            env_options=self.ENV_OPTIONS,
        )
        self.spec = RobotSpec(
            **{**self._sim.spec.__dict__, "name": "plugin:" + config.get("name", self.NAME)}
        )
        self.sent: list[np.ndarray] = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._sim.__exit__(*exc)

    # what the simulated operator uses to label and reset
    @property
    def success(self) -> bool:
        return self._sim.success

    @property
    def failed(self):
        return self._sim.failed

    def reset_scene(self, seed: int) -> None:
        self._sim.reset_scene(seed)

    def observe(self) -> Observation:
        return self._sim.observe()

    def execute(self, waypoint: np.ndarray) -> np.ndarray:
        a = np.clip(np.asarray(waypoint, np.float64), -self.max_step, self.max_step)  # safety
        sent = self._sim.execute(a)
        self.sent.append(sent)
        return sent

    def hold(self) -> None:
        self._sim.hold()

    def is_stationary(self) -> bool:
        return self._sim.is_stationary()

    def settle(self) -> None:
        self._sim.settle()


class NoExecute(SomeRobot):
    """Breaks the protocol: a robot that cannot execute a waypoint."""

    execute = None  # type: ignore[assignment]


class WrongDims(SomeRobot):
    """A spec whose dims disagree with the base."""

    def __init__(self, config: dict, *, clock, normalization) -> None:
        super().__init__(config, clock=clock, normalization=normalization)
        self.spec = RobotSpec(name="wrong", obs_dim=19, action_dim=7)


class NotASpec(SomeRobot):
    """A spec that is a plain dict, not a RobotSpec."""

    def __init__(self, config: dict, *, clock, normalization) -> None:
        super().__init__(config, clock=clock, normalization=normalization)
        self.spec = {"obs_dim": 28, "action_dim": 4}  # type: ignore[assignment]


class Raises:
    """An adapter whose hardware is not there."""

    def __init__(self, config: dict, *, clock, normalization) -> None:
        raise ConnectionError("no arm on /dev/ttyUSB0")


class ShortState(SomeRobot):
    """Measures one number too few: what a miswired sensor gives."""

    def observe(self) -> Observation:
        ob = self._sim.observe()
        return Observation(ob.state[:-1], ob.time, ob.seq)


class CameraRobot(SomeRobot):
    """An adapter with a wrist camera of its own: its spec names the frame beside the state."""

    ENV_OPTIONS = {"camera": "gripper_camera_rgb", "image_size": 16}
    NAME = "camera"
