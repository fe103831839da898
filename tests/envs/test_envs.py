"""Task environments: registry, observation layout, seeding, truncation, normalization, chunks, vectors."""

import gymnasium as gym
import numpy as np
import pytest

from pss.data.normalization import Normalization
from pss.envs import TASKS, ChunkEnv, make_env, task_spec
from pss.envs.vector import episode_ends, final_observations, info_field, make_vector_env
from pss.errors import PSSError

robosuite = pytest.importorskip("robosuite", reason="needs the robomimic extra (robosuite)")
pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")


def rollout(env, seed, n=20, act_seed=0):
    rng = np.random.default_rng(act_seed)
    obs, _ = env.reset(seed=seed)
    traj = [obs]
    for _ in range(n):
        obs, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        traj.append(obs)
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


def test_truncation_and_end_on_success():
    env = make_env("fetch-pick-place", horizon=5)
    env.reset(seed=0)
    for _t in range(5):
        _, r, term, trunc, info = env.step(np.zeros(4))
    assert trunc and not term and info["is_success"] in (True, False)
    # never-ending option: a success does not terminate
    env2 = make_env("fetch-push", end_on_success=False)
    assert env2.end_on_success is False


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
    assert ended.all() and steps.tolist() == [2, 2]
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
