"""The collapse diagnostics: the update's saturation, spread and gradient figures, and the value
check's returns against hand-computed recursions and the critic it wraps."""

import math

import numpy as np
import pytest
import torch

from pss.learning.diagnostics import ValueCheck
from pss.learning.policy import ActorPolicy
from pss.learning.rewards import RewardShaping
from pss.rl import SAC, SACConfig
from pss.rl.replay import Batch
from pss.steering.latent_env import LatentMap
from tests.linear_generator import LinearGenerator

TINY = SACConfig(hidden=(16,), batch_size=8)


def _batch(n: int = 8, obs: int = 3, act: int = 2) -> Batch:
    g = torch.Generator().manual_seed(1)
    return Batch(
        torch.randn(n, obs, generator=g),
        torch.rand(n, act, generator=g) * 2 - 1,
        -torch.rand(n, generator=g),
        torch.randn(n, obs, generator=g),
        torch.zeros(n),
    )


def _saturate_mean(sac: SAC, value: float) -> None:
    """The actor's mean head outputs ``value`` everywhere (its std head is left alone)."""
    head = sac.actor.trunk[-1]
    with torch.no_grad():
        head.weight[: sac.act_dim].zero_()
        head.bias[: sac.act_dim].fill_(value)


def test_a_saturated_mean_counts_at_the_bound_and_a_centred_one_does_not():
    sac = SAC(3, 2, 1.5, TINY, seed=0)
    _saturate_mean(sac, 10.0)
    m = sac.update(_batch())
    assert m["mean_near_bound"] == 1.0
    assert m["near_bound"] > 0.5  # unit std around u = 10: nearly every sample squashes to 1
    sac = SAC(3, 2, 1.5, TINY, seed=0)
    _saturate_mean(sac, 0.0)
    m = sac.update(_batch())
    assert m["mean_near_bound"] == 0.0
    assert 0.0 < m["near_bound"] < 0.5  # tanh(N(0, 1)) leaves |x| > 0.95 about 5 % of the time


def test_std_is_the_gaussians_spread_before_the_squash():
    for log_std in (0.0, -1.0):
        cfg = SACConfig(hidden=(16,), batch_size=8, init_log_std=log_std)
        m = SAC(3, 2, 1.5, cfg, seed=0).update(_batch())
        assert m["std"] == pytest.approx(math.exp(log_std), rel=0.05)


def test_target_spread_is_the_gap_between_the_target_critics():
    sac = SAC(3, 2, 1.5, TINY, seed=0)
    with torch.no_grad():
        for p in sac.critic_target.parameters():
            p.zero_()
        sac.critic_target.net[-1].bias[0].fill_(1.0)
        sac.critic_target.net[-1].bias[1].fill_(3.5)
    assert sac.update(_batch())["target_q_spread"] == pytest.approx(2.5)
    sac.critic_target.load_state_dict(sac.critic.state_dict())
    with torch.no_grad():  # identical members disagree nowhere
        sac.critic_target.net[-1].bias[1].copy_(sac.critic_target.net[-1].bias[0])
        for layer in sac.critic_target.net:
            for p in layer.parameters():
                p[1].copy_(p[0])
    assert sac.update(_batch())["target_q_spread"] == pytest.approx(0.0, abs=1e-6)


def test_gradient_norms_are_the_global_norms_of_the_step():
    sac = SAC(3, 2, 1.5, TINY, seed=0)
    b = _batch()
    # replay the critic's gradient on a copy before the step changes the weights
    twin = SAC(3, 2, 1.5, TINY, seed=0)
    twin.load_state_dict(sac.state_dict())
    g = torch.Generator().manual_seed(0)
    g.set_state(sac.rng.get_state())
    eps = torch.randn((1, 2, 8, 2), generator=g)
    with torch.no_grad():
        a2, logp2 = twin.actor.sample(b.next_obs, eps=eps[0, 0])
        y = b.reward + twin.cfg.gamma * (twin.critic_target(b.next_obs, a2).min(0).values - logp2)
    loss = ((twin.critic(b.obs, b.action) - y) ** 2).mean(-1).sum()
    loss.backward()
    expected = math.sqrt(sum(float(p.grad.pow(2).sum()) for p in twin.critic.parameters()))
    m = sac.update(b)
    assert m["critic_grad_norm"] == pytest.approx(expected, rel=1e-4)
    assert m["actor_grad_norm"] > 0


def test_the_diagnostics_leave_the_update_unchanged():
    """Two agents from one seed take the same steps; the new metrics only read the step."""
    a, b = SAC(3, 2, 1.5, TINY, seed=4), SAC(3, 2, 1.5, TINY, seed=4)
    ma, mb = a.update(_batch()), b.update(_batch())
    assert ma == mb
    for pa, pb in zip(a.actor.parameters(), b.actor.parameters(), strict=True):
        assert torch.equal(pa, pb)


# ------------------------------------------------------------------------------ value check
class _Policy:
    """A stand-in with ActorPolicy's surface: fixed log pi per call, what the returns read."""

    deterministic = False

    def __init__(self, logps):
        self.logps = iter(logps)

    def __call__(self, obs):
        n = obs.shape[0]
        self.last = (torch.zeros(n, 1), torch.zeros(n, 1), torch.tensor(next(self.logps)))
        return np.zeros((n, 1, 1))


class _ConstCritic(torch.nn.Module):
    def __init__(self, values):
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))
        self.values = torch.tensor(values)

    def forward(self, obs, act):
        return self.values.unsqueeze(-1).expand(-1, obs.shape[0])


def test_returns_follow_the_soft_recursion_with_the_success_tail():
    check = ValueCheck(
        _Policy([]), _ConstCritic([0.0]), alpha=0.5, gamma=0.9, shaping=RewardShaping()
    )
    ep = {"r": np.array([-4.0, -4.0, 0.0]), "logp": np.array([-1.0, -2.0, -3.0]), "success": True}
    g, gs = check.returns(ep)
    np.testing.assert_allclose(g, [-7.6, -4.0, 0.0])
    tail = 0.5 * 2.0 / 0.1  # alpha * mean(-log pi) / (1 - gamma)
    gs2 = 0.9 * tail
    gs1 = -4 + 0.9 * (gs2 + 0.5 * 3.0)
    gs0 = -4 + 0.9 * (gs1 + 0.5 * 2.0)
    np.testing.assert_allclose(gs, [gs0, gs1, gs2])
    _, gs_fail = check.returns({**ep, "success": False})
    assert gs_fail[-1] == 0.0  # a cut episode has no tail


def test_only_counted_episodes_enter_and_q_is_the_min_of_the_twins():
    # two workers; worker 1's episode ends first but is past its quota (not counted)
    policy = _Policy([[-1.0, -1.0], [-1.0, -1.0]])
    check = ValueCheck(
        policy, _ConstCritic([2.0, 5.0]), alpha=0.0, gamma=0.5, shaping=RewardShaping()
    )
    obs = np.zeros((2, 1), np.float32)
    check(obs)
    check.on_step(
        np.zeros(2),
        np.array([4, 4]),
        np.array([False, True]),
        np.array([False, False]),
        np.array([True, False]),
    )
    check(obs)
    check.on_step(
        np.array([4.0, 0.0]),
        np.array([4, 4]),
        np.array([True, False]),
        np.array([True, False]),
        np.array([True, True]),
    )
    assert len(check.episodes) == 1 and check.episodes[0]["success"]
    s = check.summary()
    assert s["eval/q"] == 2.0  # min(2, 5)
    # shaped rewards (raw - 1 per step): -4 then 0; G = [-4 + 0.5 * 0, 0]
    assert s["eval/mc_return"] == pytest.approx(-2.0)
    assert s["eval/q_bias_success"] == pytest.approx(2.0 - (-2.0))


def test_an_empty_check_reports_nan_and_a_mean_action_policy_is_refused():
    check = ValueCheck(_Policy([]), _ConstCritic([0.0]), 0.1, 0.99, RewardShaping())
    assert all(math.isnan(v) for v in check.summary().values())
    gen = LinearGenerator(np.eye(4), obs_dim=3, horizon=2, action_dim=2)
    sac = SAC(3, 4, 1.5, TINY, seed=0)
    policy = ActorPolicy(sac.actor, LatentMap(gen, None, 1.5), seed=0, deterministic=True)
    with pytest.raises(ValueError):
        ValueCheck(policy, sac.critic, 0.1, 0.99, RewardShaping())


def test_the_check_reads_the_real_critic_on_the_policys_own_samples():
    gen = LinearGenerator(np.eye(4), obs_dim=3, horizon=2, action_dim=2)
    sac = SAC(3, 4, 1.5, TINY, seed=0)
    policy = ActorPolicy(sac.actor, LatentMap(gen, None, 1.5), seed=0)
    check = ValueCheck(policy, sac.critic, 0.1, 0.99, RewardShaping())
    obs = np.random.default_rng(0).standard_normal((2, 3)).astype(np.float32)
    chunk = check(obs)
    assert chunk.shape == (2, 2, 2)
    o, z, _ = policy.last
    expected = sac.critic(o, z).min(0).values.detach().numpy()
    np.testing.assert_allclose([check._q[0][0], check._q[1][0]], expected, rtol=1e-6)
