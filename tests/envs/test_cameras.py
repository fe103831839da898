"""Camera observations from the simulator (pss.envs.rendering): an ``image.<camera>`` uint8
feature beside the task's state, rendered offscreen, reproducible from the episode seed."""

from __future__ import annotations

import numpy as np
import pytest

from pss.envs import make_env
from pss.errors import PSSError
from pss.observation import Feature

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")
CAM = "external_camera_0"


@pytest.fixture(scope="module")
def camera_env():
    env = make_env("fetch-pick-place", camera=CAM, image_size=32)
    try:
        env.reset(seed=0)  # the GL context opens at the first frame
    except PSSError as e:
        env.close()
        if "MUJOCO_GL" in str(e):
            pytest.skip(f"no offscreen rendering here: {e}")
        raise
    yield env
    env.close()


def test_the_frame_is_a_uint8_feature_beside_the_unchanged_state(camera_env):
    spec = camera_env.observation_spec
    assert list(spec) == ["state", f"image.{CAM}"]
    assert spec[f"image.{CAM}"] == Feature((32, 32, 3), "uint8", "image")
    flat = make_env("fetch-pick-place")
    try:
        o, _ = camera_env.reset(seed=5)
        f, _ = flat.reset(seed=5)
        np.testing.assert_array_equal(o["state"], f)  # the camera adds, it changes nothing
        assert camera_env.observation_space.contains(o)
        img = o[f"image.{CAM}"]
        assert img.dtype == np.uint8 and img.shape == (32, 32, 3) and img.std() > 1  # not blank
    finally:
        flat.close()


def test_the_frame_is_the_named_cameras_view_of_the_scene_now(camera_env):
    """Against an independent renderer of the same camera on the env's own simulator state,
    after the reset and after each step (not the frame before the step, not another camera)."""
    import mujoco

    sim = camera_env.unwrapped._env
    ref = mujoco.Renderer(sim.model, 32, 32)
    try:

        def view(camera: str) -> np.ndarray:
            ref.update_scene(sim.data, camera=camera)
            return ref.render().copy()

        o, _ = camera_env.reset(seed=4)
        np.testing.assert_array_equal(o[f"image.{CAM}"], view(CAM))
        for _ in range(3):
            before = o[f"image.{CAM}"]
            o, *_ = camera_env.step(np.array([0.0, 1.0, 0.0, 0.0]))
            np.testing.assert_array_equal(o[f"image.{CAM}"], view(CAM))
            assert not np.array_equal(o[f"image.{CAM}"], before)
        assert not np.array_equal(view("head_camera_rgb"), view(CAM))  # a camera of its own
    finally:
        ref.close()


def test_the_renderer_closes_with_its_env():
    env = make_env("fetch-pick-place", camera=CAM, image_size=16)
    cam = env.unwrapped._camera
    env.reset(seed=0)
    env.close()
    assert cam._renderer is None
    cam.close()  # a second close is harmless


def test_the_offscreen_default_is_egl_only_where_nothing_chose(monkeypatch):
    import sys

    from pss.envs.rendering import default_backend

    for env, mujoco_loaded, want in (
        ({}, False, "egl"),
        ({"DISPLAY": ":0"}, False, None),
        ({"MUJOCO_GL": "osmesa"}, False, "osmesa"),
        ({}, True, None),  # MuJoCo read it already: too late to choose
    ):
        for k in ("MUJOCO_GL", "DISPLAY"):
            monkeypatch.delenv(k, raising=False)
        for k, v in env.items():
            monkeypatch.setenv(k, v)
        mods = dict(sys.modules)
        if mujoco_loaded:
            mods.setdefault("mujoco", object())
        else:
            mods.pop("mujoco", None)
        monkeypatch.setattr(sys, "modules", mods)
        default_backend()
        assert __import__("os").environ.get("MUJOCO_GL") == want, (env, mujoco_loaded)


def test_frames_follow_the_scene_and_its_seed(camera_env):
    def episode(seed: int) -> list[np.ndarray]:
        o, _ = camera_env.reset(seed=seed)
        frames = [o[f"image.{CAM}"]]
        for _ in range(5):
            o, *_ = camera_env.step(np.array([1.0, 0.0, 0.0, 0.0]))  # the arm moves
            frames.append(o[f"image.{CAM}"])
        return frames

    a, b, c = episode(1), episode(1), episode(2)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))  # reproducible
    assert not np.array_equal(a[0], a[-1])  # the scene moved in the picture
    assert not np.array_equal(a[0], c[0])  # another seed places the block elsewhere


def test_a_camera_that_is_not_there_is_one_line():
    with pytest.raises(
        PSSError, match="has no camera 'nope'; its cameras: .*external_camera_0"
    ) as e:
        make_env("fetch-pick-place", camera="nope")
    assert "\n" not in str(e.value)
    with pytest.raises(PSSError, match="image_size' must be an integer >= 8"):
        make_env("fetch-pick-place", camera=CAM, image_size=4)
    with pytest.raises(PSSError, match=r"image_size' must be at most 480 \(the model's offscreen"):
        make_env("fetch-pick-place", camera=CAM, image_size=600)
    with pytest.raises(PSSError, match="image_size' must be an integer"):
        make_env("fetch-pick-place", camera=CAM, image_size=32.5)


def test_a_suite_without_rendering_refuses_the_camera():
    from pss.envs.base import TaskEnv
    from pss.tasks import task_spec

    class NoRendering(TaskEnv):  # a suite that never implemented _render_frame
        pass

    with pytest.raises(PSSError, match="has no camera rendering yet"):
        NoRendering(task_spec("fetch-pick-place"), camera="external_camera_0")


def test_camera_workers_render_after_their_parent_opened_a_gl_context():
    """A forked worker that opens an EGL context hangs under Mesa once its parent has opened
    one: camera workers are spawned, and the context opens at the first frame (Gymnasium's
    AsyncVectorEnv builds one env in the parent for its spaces). A fresh interpreter: this one
    may hold contexts of the other tests."""
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from pss.envs import make_env\n"
        "from pss.envs.vector import make_vector_env\n"
        f"e = make_env('fetch-pick-place', camera='{CAM}', image_size=16)\n"
        "e.reset(seed=0)\n"
        "e.close()\n"
        f"v = make_vector_env('fetch-pick-place', 2, None, chunk_horizon=2, camera='{CAM}', "
        "image_size=16)\n"
        "o, _ = v.reset(seed=0)\n"
        "o, *_ = v.step(np.zeros((2, 2, 4), np.float32))\n"
        f"print(o['image.{CAM}'].shape, o['image.{CAM}'].std() > 1)\n"
        "v.close()\n"
    )
    try:
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=180
        )
    except subprocess.TimeoutExpired:
        pytest.fail("the camera workers hung")
    if "MUJOCO_GL" in out.stderr:
        pytest.skip(f"no offscreen rendering here: {out.stderr.strip().splitlines()[-1]}")
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "(2, 16, 16, 3) True"


def test_the_gl_context_opens_at_the_first_frame_not_when_the_env_is_made():
    env = make_env("fetch-pick-place", camera=CAM, image_size=16)
    try:
        assert env.observation_space is not None
        assert env.unwrapped._camera._renderer is None  # reading the spaces opens nothing
        try:
            env.reset(seed=0)
        except PSSError as e:
            if "MUJOCO_GL" in str(e):
                pytest.skip(f"no offscreen rendering here: {e}")
            raise
        assert env.unwrapped._camera._renderer is not None
    finally:
        env.close()
