"""Latent-action environments: one decode per vector step, reward summation, step accounting,
Gymnasium's env checker and Stable-Baselines3 interoperability."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from pss.envs.base import ChunkEnv
from pss.steering.basis import make_basis
from pss.steering.latent_env import LatentActionEnv, LatentVectorEnv
from pss.steering.latent_map import LatentMap
from pss.steering.probe import response_spectrum
from tests.envs.test_envs import Counter
from tests.linear_generator import LinearGenerator, known_matrix


def counter_setup(n_envs=2, end=6):
    M, _ = known_matrix(8, 8, [1, 1, 1, 1, 1, 1, 1, 1])  # H=4, A=2 -> 8
    gen = LinearGenerator(0.1 * M, obs_dim=1, horizon=4, action_dim=2)
    venv = SyncVectorEnv(
        [lambda: ChunkEnv(Counter(end=end), 4)] * n_envs, autoreset_mode=AutoresetMode.SAME_STEP
    )
    return gen, venv


class CountingGen(LinearGenerator):
    calls = 0

    def decode(self, obs, noise):
        CountingGen.calls += 1
        return super().decode(obs, noise)


def test_one_decode_per_vector_step_and_reward_accounting():
    M, _ = known_matrix(8, 8, [1] * 8)
    gen = CountingGen(0.1 * M, 1, 4, 2)
    venv = SyncVectorEnv(
        [lambda: ChunkEnv(Counter(end=6), 4)] * 3, autoreset_mode=AutoresetMode.SAME_STEP
    )
    spec = response_spectrum(gen, np.zeros((4, 1)), np.zeros((4, 8)))
    env = LatentVectorEnv(venv, LatentMap(gen, make_basis(spec, 3), 1.0, seed=0))
    env.reset(seed=0)
    assert env.action_space.shape == (3, 3)
    CountingGen.calls = 0
    _, r, term, trunc, info = env.step(np.zeros((3, 3), np.float32))
    assert CountingGen.calls == 1  # one decode for all three workers
    np.testing.assert_array_equal(r, [10, 10, 10])  # 1+2+3+4 summed inside the chunk
    np.testing.assert_array_equal(info["steps"], [4, 4, 4])
    assert info["noise"].shape == (3, 8) and info["chunk"].shape == (3, 4, 2)
    _, r, term, trunc, info = env.step(np.zeros((3, 3), np.float32))
    np.testing.assert_array_equal(r, [11, 11, 11])  # 5 + 6, then the episode ends inside the chunk
    np.testing.assert_array_equal(info["steps"], [2, 2, 2])
    assert term.all() and info["is_success"].all()


class Recorder(gym.Env):
    """Observation = [reset seed, t]; records every low-level action it executes."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.action_space = gym.spaces.Box(-1, 1, (2,), np.float32)
        self.executed: list[np.ndarray] = []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s, self.t = float(seed or 0), 0
        return np.array([self.s, 0.0], np.float32), {}

    def step(self, a):
        self.executed.append(np.array(a, copy=True))
        self.t += 1
        return np.array([self.s, self.t], np.float32), 0.0, False, False, {}


class ObsLinear(LinearGenerator):
    """f(s, w) = clamp(M w + 0.1 * (s_0 - 10) + 0.01 * s_1): the chunk depends on both inputs."""

    def decode(self, obs, noise):
        out = super().decode(obs, noise).reshape(len(obs), -1)
        o = torch.as_tensor(obs, dtype=torch.float32)
        return (out + 0.1 * (o[:, :1] - 10) + 0.01 * o[:, 1:2]).clamp(-1, 1).view(-1, 4, 2)


def test_worker_i_executes_the_decode_of_its_own_observation_and_noise():
    M, _ = known_matrix(8, 8, [1] * 8)
    gen = ObsLinear(0.3 * M, obs_dim=2, horizon=4, action_dim=2)
    venv = SyncVectorEnv(
        [lambda: ChunkEnv(Recorder(), 4)] * 3, autoreset_mode=AutoresetMode.SAME_STEP
    )
    spec = response_spectrum(gen, np.zeros((4, 2)), np.zeros((4, 8)))
    env = LatentVectorEnv(venv, LatentMap(gen, make_basis(spec, 3), 1.0, seed=0))
    obs, _ = env.reset(seed=10)  # workers are seeded 10, 11, 12: distinct observations
    rng = np.random.default_rng(0)
    for _ in range(3):
        z = rng.uniform(-1, 1, (3, 3)).astype(np.float32)
        nxt, _, _, _, info = env.step(z)
        for i in range(3):
            expected = gen.decode(
                torch.as_tensor(obs[i : i + 1]), torch.as_tensor(info["noise"][i : i + 1])
            )[0]
            executed = np.stack(venv.envs[i].unwrapped.executed[-4:])
            np.testing.assert_allclose(executed, expected.numpy(), atol=1e-6)
            np.testing.assert_allclose(info["chunk"][i], executed, atol=1e-6)
        obs = nxt
    assert len({tuple(np.round(c.ravel(), 4)) for c in info["chunk"]}) == 3  # the workers differ


def test_complement_is_fresh_at_every_decode_and_full_latent_passes_w():
    gen, venv = counter_setup()
    spec = response_spectrum(gen, np.zeros((4, 1)), np.zeros((4, 8)))
    env = LatentVectorEnv(venv, LatentMap(gen, make_basis(spec, 2), 1.0, seed=0))
    env.reset(seed=0)
    z = np.full((2, 2), 0.5, np.float32)
    w1 = env.step(z)[4]["noise"]
    w2 = env.step(z)[4]["noise"]
    b = env.basis
    np.testing.assert_allclose(w1 @ b.Vk, z, atol=1e-5)  # controlled part = z
    assert np.abs((w1 - w2) @ b.Vperp).max() > 1e-3  # complement redrawn
    gen2, venv2 = counter_setup()
    full = LatentVectorEnv(venv2, LatentMap(gen2, None, 1.5))
    full.reset(seed=0)
    a = np.linspace(-2, 2, 16, dtype=np.float32).reshape(2, 8)
    np.testing.assert_allclose(full.step(a)[4]["noise"], np.clip(a, -1.5, 1.5))  # w = clip(action)


def test_single_env_wrapper_passes_env_checker():
    from gymnasium.utils.env_checker import check_env

    gen, _ = counter_setup()
    spec = response_spectrum(gen, np.zeros((4, 1)), np.zeros((4, 8)))
    env = LatentActionEnv(
        ChunkEnv(Counter(end=50, horizon=40), 4), LatentMap(gen, make_basis(spec, 3), 1.0)
    )
    check_env(env, skip_render_check=True)


@pytest.mark.slow
def test_stable_baselines3_sac_trains_on_the_latent_env():
    sb3 = pytest.importorskip("stable_baselines3", reason="needs the dev extra (stable-baselines3)")
    pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra")
    from pss.envs import make_env
    from pss.generators import load_generator
    from pss.generators.zoo import builtin_checkpoint

    gen = load_generator(builtin_checkpoint("fetch-pick-place", "diffusion"))
    spec = response_spectrum(
        gen, np.zeros((8, gen.obs_dim), np.float32), np.random.default_rng(0).normal(size=(8, 16))
    )
    env = LatentActionEnv(
        ChunkEnv(make_env("fetch-pick-place", normalization=gen.normalization), 4),
        LatentMap(gen, make_basis(spec, 8), 1.5),
    )
    model = sb3.SAC(
        "MlpPolicy",
        env,
        learning_starts=50,
        batch_size=32,
        policy_kwargs={"net_arch": [32, 32]},
        seed=0,
        device="cpu",
    )
    model.learn(total_timesteps=300)
    assert model.num_timesteps == 300
    # what SB3 sends is our latent: the executed noise keeps its action on V_k and the chunk is
    # the decode of that noise at the observation
    obs, _ = env.reset(seed=0)
    a, _ = model.predict(obs, deterministic=True)
    _, _, _, _, info = env.step(a)
    b = env.latent.basis
    np.testing.assert_allclose(info["noise"] @ b.Vk, np.clip(a, -1.5, 1.5), atol=1e-5)
    ref = gen.decode(torch.as_tensor(obs[None]), torch.as_tensor(info["noise"][None]))[0]
    np.testing.assert_allclose(info["chunk"], ref.numpy(), atol=1e-6)
