"""RoboMimic Lift / Can / Square on robosuite 1.5.2 (MuJoCo < 3.4), low-dim observations, and
optionally one camera (``camera="agentview"`` or ``"robot0_eye_in_hand"``, docs/tasks.md).

Settings of the RoboMimic MH datasets (docs/tasks.md): Panda, OSC_POSE delta control (outputs
+/-0.05 m and +/-0.5 rad, kp 150; robosuite's ``BASIC`` composite controller), control_freq 20,
gripper command last (+1 closes). Observation in RoboMimic's order::

    robot0_eef_pos (3) | robot0_eef_quat (4, xyzw) | robot0_gripper_qpos (2) | object (10 / 14)

The observation is robosuite 1.4.1's, the version that wrote the RoboMimic MH ``low_dim_v141``
files DPPO's checkpoints were trained on (docs/observations.md; each entry was checked against both
versions' source, README "Observations"):

- ``object`` is assembled from the named keys in 1.4.1's order (object pose first, then the
  object-to-gripper relative pose), because robosuite 1.5's ``object-state`` reverses it;
- Lift's ``gripper_to_cube_pos`` is ``eef_pos - cube_pos`` as in 1.4.1; robosuite 1.5.2 computes
  ``cube_pos - eef_pos``, so the three entries are recomputed here;
- Can's and Square's object-in-gripper pose is recomputed from the current object and gripper
  poses with robosuite's own transforms, as 1.4.1 did: 1.5.2 evaluates its relative sensors
  before the object's pose sensors, so its relative pose is one control step stale;
- the observation right after ``reset`` is recomputed so no relative entry is zero.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pss.envs.base import TaskEnv, TaskSpec
from pss.errors import MissingExtraError, PSSError
from pss.utils.quiet import quiet_import

# Keys of the 'object' block in RoboMimic's (robosuite <= 1.4) order.
OBJECT_KEYS: dict[str, list[str]] = {
    "Lift": ["cube_pos", "cube_quat", "gripper_to_cube_pos"],
    "PickPlaceCan": ["Can_pos", "Can_quat", "Can_to_robot0_eef_pos", "Can_to_robot0_eef_quat"],
    "NutAssemblySquare": [
        "SquareNut_pos",
        "SquareNut_quat",
        "SquareNut_to_robot0_eef_pos",
        "SquareNut_to_robot0_eef_quat",
    ],
}
ROBOT_KEYS = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"]


def _import_robosuite():
    try:
        with quiet_import(("robosuite_logs",)):  # robosuite's page of import-time warnings
            import robosuite
            from robosuite.controllers import load_composite_controller_config
    except ImportError as e:  # pragma: no cover - depends on the install
        raise MissingExtraError("robosuite", "robomimic", "The RoboMimic tasks") from e
    return robosuite, load_composite_controller_config


def _set_rng(obj: Any, rng: np.random.Generator) -> None:
    """Point a placement sampler (and its children) at ``rng``."""
    if obj is None:
        return
    if hasattr(obj, "rng"):
        obj.rng = rng
    for child in getattr(obj, "samplers", {}).values():
        _set_rng(child, rng)


class RoboMimicEnv(TaskEnv):
    """A robosuite manipulation task with RoboMimic's low-dim observation."""

    def __init__(self, spec: TaskSpec, lite_physics: bool = False, **kw) -> None:
        super().__init__(spec, **kw)
        suite, load_cfg = _import_robosuite()
        controller = load_cfg(controller="BASIC", robot="Panda")
        self.sim = suite.make(
            spec.sim_name,
            robots="Panda",
            controller_configs=controller,
            has_renderer=False,
            has_offscreen_renderer=False,
            use_camera_obs=False,
            use_object_obs=True,
            control_freq=20,
            reward_shaping=False,
            ignore_done=True,
            horizon=10**6,  # PSS applies the time limit itself (truncation)
            hard_reset=False,  # do not reload the model at every reset
            lite_physics=lite_physics,
            **spec.kwargs,
        )
        self._keys = ROBOT_KEYS + OBJECT_KEYS[spec.sim_name]
        from robosuite.utils import transform_utils

        self._T = transform_utils
        self._od: dict[str, np.ndarray] = {}
        self._camera = None
        if self.camera is not None:
            # robosuite's cameras (agentview, robot0_eye_in_hand, ...) rendered by PSS's one
            # renderer on robosuite's own MuJoCo model: the same view as robosuite's camera
            # observations, right way up (robosuite's are upside down; robomimic flips them),
            # and only the chosen camera is drawn. hard_reset=False keeps the model alive.
            from pss.envs.rendering import CameraRenderer

            try:
                self._camera = CameraRenderer(
                    self.sim.sim.model._model,
                    self.camera,
                    self.image_size,
                    spec.name,
                    hidden_geom_groups=(0,),  # robosuite's render_collision_mesh=False
                )
            except PSSError:
                self.sim.close()  # a refused camera leaves nothing open
                raise

    def _flat(self, od: dict[str, np.ndarray]) -> np.ndarray:
        od = dict(od)
        eef_pos, eef_quat = np.asarray(od["robot0_eef_pos"]), np.asarray(od["robot0_eef_quat"])
        if self.task.sim_name == "Lift":  # 1.4.1's sign (robosuite 1.5.2 flips it)
            od["gripper_to_cube_pos"] = eef_pos - np.asarray(od["cube_pos"])
        else:
            # The object's pose in the gripper frame, from this step's poses, as robosuite 1.4.1
            # computed it. robosuite 1.5.2 evaluates the relative sensors before the object's
            # own pose sensors, so its relative pose lags the object by one control step.
            obj = OBJECT_KEYS[self.task.sim_name][0][: -len("_pos")]
            rel_pos, rel_quat = self._T.mat2pose(
                self._T.pose_in_A_to_pose_in_B(
                    self._T.pose2mat((od[f"{obj}_pos"], od[f"{obj}_quat"])),
                    self._T.pose_inv(self._T.pose2mat((eef_pos, eef_quat))),
                )
            )
            od[f"{obj}_to_robot0_eef_pos"], od[f"{obj}_to_robot0_eef_quat"] = rel_pos, rel_quat
        self._od = od
        return np.concatenate([np.asarray(od[k], dtype=np.float64).reshape(-1) for k in self._keys])

    def _reset_raw(self, seed: int | None) -> np.ndarray:
        if seed is not None:
            rng = np.random.default_rng(seed)
            self.sim.rng = rng
            _set_rng(getattr(self.sim, "placement_initializer", None), rng)
        self.sim.reset()
        return self._flat(self.sim._get_observations(force_update=True))

    def _step_raw(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        od, _, _, _ = self.sim.step(action)
        return self._flat(od), bool(self.sim._check_success())

    def _render_frame(self) -> np.ndarray:
        return self._camera.frame(self.sim.sim.data._data)

    def raw_state(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v).copy() for k, v in self._od.items()}

    def object_position(self) -> np.ndarray | None:
        key = OBJECT_KEYS[self.task.sim_name][0]  # cube_pos / Can_pos / SquareNut_pos
        return np.asarray(self._od[key], np.float64).copy() if key in self._od else None

    def close(self) -> None:
        if self._camera is not None:
            self._camera.close()
        self.sim.close()
        super().close()
