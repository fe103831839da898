"""SAC: the target applies gamma once per transition, it solves a small continuous task, and its
state round-trips; the replay buffer stores and restores exactly."""

import numpy as np
import torch

from pss.rl import SAC, ReplayBuffer, SACConfig
from pss.rl.replay import Batch

SMALL = SACConfig(hidden=(64, 64), batch_size=64, init_temperature=0.1, target_entropy=None)


def test_critic_target_discounts_once_and_ignores_bootstrap_at_termination():
    sac = SAC(3, 2, 1.0, SACConfig(hidden=(8,), gamma=0.9, backup_entropy=False), seed=0)
    with torch.no_grad():  # target critics output the constant 5
        for p in sac.critic_target.parameters():
            p.zero_()
        sac.critic_target.net[-1].bias.fill_(5.0)
        for p in sac.critic.parameters():
            p.zero_()
    b = Batch(
        torch.zeros(4, 3),
        torch.zeros(4, 2),
        torch.tensor([1.0, 2.0, 3.0, -4.0]),
        torch.zeros(4, 3),
        torch.tensor([0.0, 0.0, 1.0, 1.0]),
    )
    m = sac.update(b)
    y = torch.tensor([1 + 0.9 * 5, 2 + 0.9 * 5, 3.0, -4.0])
    assert abs(m["target_q"] - float(y.mean())) < 1e-5
    # the critic (all zeros before the step) had squared error sum over the 2 critics of mean(y^2)
    assert abs(m["critic_loss"] - 2 * float((y**2).mean())) < 1e-4


def test_sac_solves_a_contextual_bandit():
    # reward = -||a - 0.6 * tanh(s)||^2, one-step episodes: the optimal action depends on the state
    rng = np.random.default_rng(0)
    sac = SAC(2, 2, 1.0, SMALL, seed=0)
    rb = ReplayBuffer(20000, 2, 2)

    def reward(s, a):
        return -((a - 0.6 * np.tanh(s)) ** 2).sum(-1)

    for _it in range(60):
        s = rng.uniform(-2, 2, (64, 2)).astype(np.float32)
        a = sac.act(s)
        rb.add(s, a, reward(s, a), s, np.ones(64))
        sac.update(rb.sample(20, 64, sac.rng))
    s = rng.uniform(-2, 2, (512, 2)).astype(np.float32)
    learned = reward(s, sac.act(s, deterministic=True)).mean()
    random = reward(s, rng.uniform(-1, 1, (512, 2))).mean()
    assert learned > -0.02 and random < -0.5


def test_state_dict_round_trip_continues_identically():
    rb = ReplayBuffer(1000, 3, 2)
    rng = np.random.default_rng(1)
    rb.add(
        rng.normal(size=(500, 3)),
        rng.uniform(-1, 1, (500, 2)),
        rng.normal(size=500),
        rng.normal(size=(500, 3)),
        np.zeros(500),
    )
    a = SAC(3, 2, 1.5, SMALL, seed=3)
    a.update(rb.sample(5, 32, a.rng))
    b = SAC(3, 2, 1.5, SMALL, seed=99)
    b.load_state_dict(a.state_dict())
    ma = a.update(rb.sample(5, 32, a.rng))
    mb = b.update(rb.sample(5, 32, b.rng))
    assert ma == mb
    obs = torch.zeros(4, 3)
    np.testing.assert_array_equal(a.act(obs, deterministic=True), b.act(obs, deterministic=True))


def test_replay_ring_buffer_and_save_load(tmp_path):
    rb = ReplayBuffer(5, 2, 1)
    for i in range(7):
        rb.add(np.full((1, 2), i), np.full((1, 1), i), [i], np.full((1, 2), i + 1), [i % 2])
    assert len(rb) == 5 and sorted(rb.reward.tolist()) == [2, 3, 4, 5, 6]
    rb.save(tmp_path / "r.npz")
    rb2 = ReplayBuffer(5, 2, 1)
    rb2.load(tmp_path / "r.npz")
    assert torch.equal(rb.obs, rb2.obs) and rb2.ptr == rb.ptr and rb2.size == 5


def test_actions_respect_the_bound_and_log_prob_is_a_density():
    sac = SAC(2, 1, 1.5, SMALL, seed=0)
    a = sac.act(np.zeros((10000, 2), np.float32))
    assert np.abs(a).max() <= 1.5
    # numerically integrate exp(log pi) over the action interval: ~1
    with torch.no_grad():
        mean, log_std = sac.actor.dist_params(torch.zeros(1, 2))
        xs = torch.linspace(-1.5 + 1e-4, 1.5 - 1e-4, 20001)
        u = torch.atanh(xs / 1.5)
        std = log_std.exp()[0, 0]
        logn = -0.5 * ((u - mean[0, 0]) / std) ** 2 - torch.log(std) - 0.5 * np.log(2 * np.pi)
        logp = logn - torch.log(1.5 * (1 - torch.tanh(u) ** 2))
        integral = torch.trapezoid(logp.exp(), xs)
    assert abs(float(integral) - 1.0) < 1e-2
