"""Fetch tasks from Gymnasium-Robotics (MuJoCo): ``fetch-pick-place`` and ``fetch-push``.

Observation = ``observation`` (25) concatenated with ``desired_goal`` (3): 28 dims. Action: 4 dims
(end-effector displacement and gripper), in [-1, 1]. Success is the environment's own criterion
(object within 5 cm of the goal, ``info["is_success"]``); horizon 50 steps. These run about 6x
faster than robosuite, which makes them the CPU-scale test bed.
"""

from __future__ import annotations

import numpy as np

from pss.envs.base import TaskEnv, TaskSpec
from pss.errors import MissingExtraError, PSSError
from pss.utils.quiet import quiet_import


def _import_robotics():
    try:
        import gymnasium as gym

        with quiet_import():  # gymnasium-robotics prints a notice about Adroit versions
            import gymnasium_robotics
    except ImportError as e:  # pragma: no cover - depends on the install
        raise MissingExtraError("gymnasium_robotics", "fetch", "The Fetch tasks") from e
    gym.register_envs(gymnasium_robotics)
    return gym


class FetchTaskEnv(TaskEnv):
    """A Gymnasium-Robotics Fetch environment with PSS's task interface."""

    def __init__(self, spec: TaskSpec, **kw) -> None:
        super().__init__(spec, **kw)
        gym = _import_robotics()
        # The unwrapped env: PSS applies its own time limit (truncation) and success handling.
        self._env = gym.make(spec.sim_name).unwrapped
        self._last: dict[str, np.ndarray] = {}
        self._camera = None
        if self.camera is not None:
            from pss.envs.rendering import CameraRenderer

            try:
                self._camera = CameraRenderer(
                    self._env.model, self.camera, self.image_size, spec.name
                )
            except PSSError:
                self._env.close()  # a refused camera leaves nothing open
                raise

    def _render_frame(self) -> np.ndarray:
        return self._camera.frame(self._env.data)

    def _flat(self, o: dict[str, np.ndarray]) -> np.ndarray:
        self._last = o
        return np.concatenate([o["observation"], o["desired_goal"]]).astype(np.float64)

    def _reset_raw(self, seed: int | None) -> np.ndarray:
        o, _ = self._env.reset(seed=seed)
        return self._flat(o)

    def _step_raw(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        o, _, _, _, info = self._env.step(action.astype(np.float32))
        return self._flat(o), bool(info.get("is_success", 0.0) > 0.5)

    def raw_state(self) -> dict[str, np.ndarray]:
        o = self._last["observation"]
        return {
            "grip_pos": o[0:3].copy(),
            "object_pos": o[3:6].copy(),
            "object_rel_pos": o[6:9].copy(),
            "gripper_state": o[9:11].copy(),
            "object_rot": o[11:14].copy(),
            "goal": self._last["desired_goal"].copy(),
            "achieved_goal": self._last["achieved_goal"].copy(),
        }

    def object_position(self) -> np.ndarray | None:
        return self._last["observation"][3:6].astype(np.float64).copy()

    def close(self) -> None:
        if self._camera is not None:
            self._camera.close()
        self._env.close()
        super().close()
