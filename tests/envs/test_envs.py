"""Task environments: registry, observation layout, seeding, truncation, normalization, chunks, vectors."""

import time

import gymnasium as gym
import numpy as np
import pytest

from pss.data.normalization import Normalization
from pss.envs import TASKS, ChunkEnv, TaskEnv, TaskSpec, make_env, task_spec
from pss.envs.vector import episode_ends, final_observations, info_field, make_vector_env
from pss.errors import PSSError

robosuite = pytest.importorskip("robosuite", reason="needs the robomimic extra (robosuite)")
pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")


def rollout(env, seed, n=20, act_seed=0):
    """The observations of a random rollout, ``[n + 1, obs_dim]`` (named features as their
    vector part, in the task's order)."""
    spec = env.unwrapped.observation_spec
    flat = (lambda o: o) if spec.is_state else spec.vector_part  # noqa: E731
    rng = np.random.default_rng(act_seed)
    obs, _ = env.reset(seed=seed)
    traj = [flat(obs)]
    for _ in range(n):
        obs, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        traj.append(flat(obs))
    return np.array(traj)


def test_unknown_task_lists_known_names():
    with pytest.raises(
        PSSError, match="unknown task 'lfit'; known tasks: robomimic-lift, robomimic-can"
    ):
        task_spec("lfit")


@pytest.mark.parametrize("task", list(TASKS))
def test_observation_dims_and_seeded_reproduction(task):
    env = make_env(task)
    spec = task_spec(task)
    a, b = rollout(env, seed=11, n=8), rollout(env, seed=11, n=8)
    assert a.shape == (9, spec.obs_dim)
    np.testing.assert_array_equal(a, b)
    c = rollout(env, seed=12, n=8)
    assert np.abs(a[0] - c[0]).max() > 1e-4  # another seed places the object elsewhere
    env.close()


def test_robomimic_observation_order_and_relative_pose_after_reset():
    env = make_env("robomimic-can")
    obs, _ = env.reset(seed=3)
    od = env.raw_state()
    np.testing.assert_allclose(obs[:3], od["robot0_eef_pos"], atol=1e-6)
    np.testing.assert_allclose(obs[3:7], od["robot0_eef_quat"], atol=1e-6)
    np.testing.assert_allclose(obs[9:12], od["Can_pos"], atol=1e-6)  # object pose first (old order)
    assert np.abs(obs[16:19]).max() > 1e-3  # Can_to_robot0_eef_pos is not zero right after reset
    env.close()


class Scripted(TaskEnv):
    """A TaskEnv whose simulator succeeds from step ``success_at`` on: raw obs = [t, a_0]."""

    def __init__(self, success_at=3, **kw):
        super().__init__(TaskSpec("scripted", 2, 2, 8, "test", "none", "none"), **kw)
        self.success_at = success_at

    def _reset_raw(self, seed):
        self.t = 0
        return np.zeros(2)

    def _step_raw(self, action):
        self.t += 1
        return np.array([self.t, action[0]]), self.t >= self.success_at


def test_end_on_success_terminates_at_the_first_success():
    env = Scripted(end_on_success=True)
    env.reset(seed=0)
    out = [env.step(np.zeros(2))[1:4] for _ in range(3)]
    assert out == [(0.0, False, False), (0.0, False, False), (1.0, True, False)]


def test_without_end_on_success_the_episode_runs_to_the_time_limit():
    """DSRL's rule, which every preset trains with: success never terminates; the reward stays
    1 while success holds; the episode ends by truncation at the horizon (8)."""
    env = ChunkEnv(Scripted(end_on_success=False), 4)
    env.reset(seed=0)
    _, r1, term1, trunc1, info1 = env.step(np.zeros((4, 2)))
    assert (r1, term1, trunc1, info1["steps"], info1["is_success"]) == (2.0, False, False, 4, True)
    _, r2, term2, trunc2, info2 = env.step(np.zeros((4, 2)))
    assert (r2, term2, trunc2, info2["steps"]) == (4.0, False, True, 4)
    fetch = make_env("fetch-pick-place", horizon=5)  # a real task: truncation, never termination
    fetch.reset(seed=0)
    ends = [fetch.step(np.zeros(4))[2:4] for _ in range(5)]
    assert ends[-1] == (False, True) and not any(t for t, _ in ends)


def test_normalized_and_raw_envs_step_identically_under_unnormalize_action():
    n = Normalization(
        -np.ones(28) * 3, np.ones(28) * 2, -np.r_[0.8, 0.5, 0.6, 0.9], np.r_[0.6, 0.7, 0.2, 0.9]
    )
    env, raw = make_env("fetch-push", normalization=n), make_env("fetch-push")
    obs, _ = env.reset(seed=5)
    robs, _ = raw.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(15):
        a = rng.uniform(-1, 1, 4)
        obs, r, *_ = env.step(a)
        robs, rr, *_ = raw.step(n.unnormalize_action(a))
        np.testing.assert_allclose(obs, n.normalize_obs(robs), atol=1e-5)
        assert r == rr
    assert np.abs(robs[:3] - raw.reset(seed=5)[0][:3]).max() > 1e-3  # the actions moved the arm


def _quat_to_mat(q):
    """Rotation matrix of a quaternion in robosuite's xyzw order (numpy, independent of robosuite)."""
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _observations(task, seed, n=6):
    env = make_env(task)
    obs = [env.reset(seed=seed)[0]]
    rng = np.random.default_rng(seed)
    for _ in range(n):
        obs.append(env.step(np.r_[rng.uniform(-0.5, 0.5, 6), 1.0])[0])
    env.close()
    return obs


def test_lift_relative_block_is_eef_minus_cube_as_in_robosuite_141():
    """robosuite 1.4.1 (MH low_dim_v141, DPPO's checkpoints): gripper_to_cube_pos = eef - cube.
    robosuite 1.5.2 flips it; the env must emit 1.4.1's sign."""
    for obs in _observations("robomimic-lift", 2):
        eef, cube, rel = obs[0:3], obs[9:12], obs[16:19]
        np.testing.assert_allclose(rel, eef - cube, atol=1e-6)
        assert np.abs(rel).max() > 1e-3


@pytest.mark.parametrize("task", ["robomimic-can", "robomimic-square"])
def test_can_and_square_relative_pose_is_the_object_in_the_gripper_frame(task):
    """object = [pos, quat, rel_pos, rel_quat]: rel_pos = R_eef^T (p_obj - p_eef) and
    R(rel_quat) = R_eef^T R_obj, with the eef frame at the grip site position and the hand
    body's orientation (robot0_eef_quat), the same in robosuite 1.4.1 and 1.5.2."""
    for obs in _observations(task, 4):
        p_eef, R_eef = obs[0:3], _quat_to_mat(obs[3:7])
        p_obj, R_obj = obs[9:12], _quat_to_mat(obs[12:16])
        np.testing.assert_allclose(obs[16:19], R_eef.T @ (p_obj - p_eef), atol=1e-5)
        np.testing.assert_allclose(_quat_to_mat(obs[19:23]), R_eef.T @ R_obj, atol=1e-5)


def test_normalized_interface_and_bad_statistics():
    spec = task_spec("fetch-push")
    n = Normalization(np.zeros(28), np.ones(28), -np.ones(4) * 0.5, np.ones(4) * 0.5)
    env = make_env("fetch-push", normalization=n)
    obs, _ = env.reset(seed=0)
    raw = make_env("fetch-push")
    robs, _ = raw.reset(seed=0)
    np.testing.assert_allclose(obs, n.normalize_obs(robs), atol=1e-6)
    with pytest.raises(PSSError, match="obs/action dims 19/7 but task 'fetch-push' has 28/4"):
        make_env(
            "fetch-push",
            normalization=Normalization(np.zeros(19), np.ones(19), -np.ones(7), np.ones(7)),
        )
    with pytest.raises(PSSError, match="zero range"):
        make_env(
            "fetch-push",
            normalization=Normalization(
                np.zeros(28), np.ones(28), np.zeros(4), np.r_[1, 1, 1, 0.0]
            ),
        )
    with pytest.raises(PSSError, match=r"must have shape \[4\]"):
        env.step(np.zeros(7))
    assert spec.horizon == 50


def test_gymnasium_registration_and_env_checker():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("fetch-pick-place")
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


class Counter(gym.Env):
    """Reward t at step t; terminates at step ``end``."""

    def __init__(self, end=6, horizon=100):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1, 1, (2,), np.float32)
        self.end, self.horizon = end, horizon

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, a):
        self.t += 1
        return (
            np.array([self.t], np.float32),
            float(self.t),
            self.t >= self.end,
            self.t >= self.horizon,
            {"is_success": self.t >= self.end},
        )


def test_chunk_env_sums_rewards_and_stops_at_the_end():
    env = ChunkEnv(Counter(end=6), 4)
    env.reset()
    _, r, term, trunc, info = env.step(np.zeros((4, 2)))
    assert r == 1 + 2 + 3 + 4 and info["steps"] == 4 and not term
    _, r, term, trunc, info = env.step(np.zeros((4, 2)))
    assert r == 5 + 6 and info["steps"] == 2 and term and info["is_success"]
    with pytest.raises(PSSError, match=r"chunk must have shape \[4, 2\]"):
        env.step(np.zeros((3, 2)))


@pytest.mark.parametrize("asynchronous", [False, True])
def test_vector_autoreset_exposes_final_obs_and_success(asynchronous):
    v = make_vector_env(
        "fetch-pick-place", 2, chunk_horizon=4, asynchronous=asynchronous, horizon=10
    )
    obs, _ = v.reset(seed=5)
    assert (
        obs.shape == (2, 28) and np.abs(obs[0] - obs[1]).max() > 1e-4
    )  # workers seeded differently
    first = obs.copy()
    ends = 0
    for _ in range(3):  # 4 + 4 + 2 steps -> truncation at the third chunk
        obs, r, term, trunc, info = v.step(np.zeros((2, 4, 4)))
        ended = episode_ends(term, trunc)
        steps = info_field(info, "steps", ended)
        ends += int(ended.sum())
    assert ended.all() and steps.tolist() == [2, 2] and ends == 2  # once per worker, at the end
    final = final_observations(obs, info, ended)
    assert np.abs(final - obs).max() > 1e-4  # s' of the ended episode, not the next reset obs
    assert info_field(info, "is_success", ended).dtype == bool
    v.close()
    v2 = make_vector_env(
        "fetch-pick-place", 2, chunk_horizon=4, asynchronous=asynchronous, horizon=10
    )
    again, _ = v2.reset(seed=5)
    np.testing.assert_array_equal(again, first)
    v2.close()


def test_async_workers_leave_ctrl_c_to_their_run_and_die_on_terminate():
    """A Ctrl-C reaches the whole process group; the workers must go on stepping (the run decides
    when they end), and ``close(terminate=True)`` must end them at once, mid-step or not. The
    run's own signal handlers are untouched (Gymnasium also builds one env in the run)."""
    import os
    import signal

    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    v = make_vector_env("fetch-pick-place", 2, chunk_horizon=4, horizon=10)
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    v.reset(seed=0)
    workers = list(v.unwrapped.processes)
    for w in workers:
        os.kill(w.pid, signal.SIGINT)
    time.sleep(0.5)
    assert all(w.is_alive() for w in workers)  # the Ctrl-C was not theirs to act on
    obs, *_ = v.step(np.zeros((2, 4, 4)))  # ... and they still step
    assert obs.shape == (2, 28)
    v.unwrapped.step_async(np.zeros((2, 4, 4)))  # a step in flight, as when a run is stopped
    t0 = time.time()
    v.close(terminate=True)
    assert time.time() - t0 < 10 and not any(w.is_alive() for w in workers)
