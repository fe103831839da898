"""RoboMimic camera observations: PSS's renderer on robosuite's model gives robosuite's own
camera observation (flipped the right way up, as robomimic does), for the camera asked."""

from __future__ import annotations

import numpy as np
import pytest

from pss.envs import make_env
from pss.errors import PSSError
from pss.observation import Feature

pytest.importorskip("robosuite", reason="needs the robomimic extra (robosuite)")
SIZE = 48
_KINEMATICS = (
    "qpos", "qvel", "xpos", "xmat", "xquat", "xipos", "ximat", "geom_xpos", "geom_xmat",
    "site_xpos", "site_xmat", "cam_xpos", "cam_xmat", "light_xpos", "light_xdir",
)  # fmt: skip


def _camera_env(camera: str):
    env = make_env("robomimic-lift", camera=camera, image_size=SIZE)
    try:
        env.reset(seed=0)  # the GL context opens at the first frame
        return env
    except PSSError as e:
        env.close()
        if "MUJOCO_GL" in str(e):
            pytest.skip(f"no offscreen rendering here: {e}")
        raise


def _robosuites_own(camera: str):
    """robosuite's Lift with its own camera observations, as the RoboMimic datasets were
    rendered (use_camera_obs=True; collision meshes hidden, its default)."""
    from pss.envs.robomimic import _import_robosuite

    suite, load = _import_robosuite()
    return suite.make(
        "Lift",
        robots="Panda",
        controller_configs=load(controller="BASIC", robot="Panda"),
        has_renderer=False,
        has_offscreen_renderer=True,
        use_camera_obs=True,
        camera_names=camera,
        camera_heights=SIZE,
        camera_widths=SIZE,
        use_object_obs=True,
        control_freq=20,
        reward_shaping=False,
        ignore_done=True,
        horizon=10**6,
        hard_reset=False,
    )


@pytest.mark.parametrize("camera", ["agentview", "robot0_eye_in_hand"])
def test_the_frame_is_robosuites_camera_observation_of_the_same_state(camera):
    env, ref = _camera_env(camera), _robosuites_own(camera)
    try:
        spec = env.observation_spec
        assert list(spec) == ["state", f"image.{camera}"]
        assert spec[f"image.{camera}"] == Feature((SIZE, SIZE, 3), "uint8", "image")
        ref.reset()
        o, _ = env.reset(seed=3)
        rng, previous = np.random.default_rng(0), None
        for step in range(4):
            # robosuite's renderer draws PSS's simulator state: the kinematics MuJoCo left
            # after the step, copied as they are (no forward pass, as robosuite renders them)
            src, dst = env.unwrapped.sim.sim.data._data, ref.sim.data._data
            for field in _KINEMATICS:
                getattr(dst, field)[:] = getattr(src, field)
            theirs = ref._get_observations(force_update=True)[f"{camera}_image"][::-1]
            ours = o[f"image.{camera}"]
            assert ours.dtype == np.uint8 and ours.std() > 1  # a scene, not a blank
            same = (ours == theirs).all(axis=-1).mean()
            # the two GL contexts differ in a few edge pixels, nowhere else
            assert same > 0.985, f"step {step}: only {same:.3f} of the pixels agree"
            if previous is not None:  # and not the frame before the step
                assert (previous == theirs).all(axis=-1).mean() < same - 0.05
            previous = ours
            o, *_ = env.step(rng.uniform(-1, 1, 7).astype(np.float32))
    finally:
        env.close()
        ref.close()


def test_the_two_cameras_see_different_things():
    a, b = _camera_env("agentview"), _camera_env("robot0_eye_in_hand")
    try:
        oa, _ = a.reset(seed=1)
        ob, _ = b.reset(seed=1)
        diff = np.abs(oa["image.agentview"].astype(int) - ob["image.robot0_eye_in_hand"]).mean()
        assert diff > 10
    finally:
        a.close()
        b.close()


def test_an_unknown_robosuite_camera_is_one_line_naming_the_cameras():
    with pytest.raises(PSSError, match=r"no camera 'wrist'; its cameras: .*agentview.*eye_in_hand"):
        make_env("robomimic-lift", camera="wrist", image_size=SIZE)
