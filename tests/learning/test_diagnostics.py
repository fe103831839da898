"""The collapse diagnostics: the update's saturation, spread and gradient figures, and the value
check's returns against hand-computed recursions and the critic it wraps."""

import math

import numpy as np
import pytest
import torch

from pss.learning.diagnostics import ValueCheck
from pss.learning.policy import SteeringPolicy
from pss.learning.rewards import RewardShaping
from pss.observation import ObservationSpec
from pss.rl import SAC, SACConfig
from pss.rl.replay import Batch
from pss.steering.latent_map import LatentMap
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


def _replayed_actor_sample(sac: SAC, b: Batch):
    """The update's own actor sample at ``b.obs`` (its noise replayed from a copy of sac.rng),
    computed before the step: ``(action [B, a], mean, log_std, eps)``."""
    g = torch.Generator().manual_seed(0)
    g.set_state(sac.rng.get_state())
    eps = torch.randn((1, 2, len(b.obs), sac.act_dim), generator=g)
    with torch.no_grad():
        a, _, mean, log_std = sac.actor.sample_stats(b.obs, eps=eps[0, 1])
    return a, mean, log_std, eps


def test_a_saturated_mean_counts_at_the_bound_and_a_centred_one_does_not():
    for centre in (10.0, 0.0, 1.9):
        sac = SAC(ObservationSpec.state(3), 2, 1.5, TINY, seed=0)
        _saturate_mean(sac, centre)
        b = _batch()
        a, _, _, _ = _replayed_actor_sample(sac, b)
        m = sac.update(b)
        # the share of unit-box coordinates (a / bound) beyond 0.95, of the samples and the mean
        assert m["near_bound"] == pytest.approx(float(((a / 1.5).abs() > 0.95).float().mean()))
        assert m["mean_near_bound"] == (1.0 if centre > 1.84 else 0.0)  # atanh(0.95) = 1.83
    assert 0.0 < m["near_bound"] < 1.0  # at u = 1.9 some samples fall inside, some beyond


def test_std_is_the_gaussians_mean_spread_before_the_squash():
    sac = SAC(ObservationSpec.state(3), 2, 1.5, TINY, seed=0)
    head = sac.actor.trunk[-1]
    lo, hi = sac.actor.log_std_min, sac.actor.log_std_max
    want = np.array([0.3, 1.2])  # a different std per coordinate: the arithmetic mean is 0.75
    raw = np.arctanh(2 * (np.log(want) - lo) / (hi - lo) - 1)
    with torch.no_grad():
        head.weight[2:].zero_()
        head.bias[2:] = torch.tensor(raw, dtype=torch.float32)
    assert sac.update(_batch())["std"] == pytest.approx(0.75, rel=1e-4)


def test_target_spread_is_the_gap_between_the_target_critics():
    sac = SAC(ObservationSpec.state(3), 2, 1.5, TINY, seed=0)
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
    sac = SAC(ObservationSpec.state(3), 2, 1.5, TINY, seed=0)
    b = _batch()
    # replay the critic's gradient on a copy before the step changes the weights
    twin = SAC(ObservationSpec.state(3), 2, 1.5, TINY, seed=0)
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


def test_the_actor_gradient_norm_is_that_of_its_own_loss():
    # a critic step of lr 1e-12 leaves the critic as it was, so the actor's gradient can be
    # recomputed on a copy taken before the update
    cfg = SACConfig(hidden=(16,), batch_size=8, critic_lr=1e-12)
    sac = SAC(ObservationSpec.state(3), 2, 1.5, cfg, seed=0)
    twin = SAC(ObservationSpec.state(3), 2, 1.5, cfg, seed=0)
    twin.load_state_dict(sac.state_dict())
    b = _batch()
    _, _, _, eps = _replayed_actor_sample(sac, b)
    a, logp = twin.actor.sample(b.obs, eps=eps[0, 1])
    loss = (twin.alpha * logp - twin.critic(b.obs, a).min(0).values).mean()
    loss.backward()
    expected = math.sqrt(sum(float(p.grad.pow(2).sum()) for p in twin.actor.parameters()))
    assert sac.update(b)["actor_grad_norm"] == pytest.approx(expected, rel=1e-3)


# ------------------------------------------------------------------------------ value check
class _Policy:
    """A stand-in with SteeringPolicy's surface: fixed log pi per call, what the returns read."""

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
    policy = _Policy([[-1.0, -1.0], [-2.0, -1.0]])
    check = ValueCheck(
        policy, _ConstCritic([5.0, 2.0]), alpha=0.5, gamma=0.5, shaping=RewardShaping()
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
    assert s["eval/q"] == 2.0  # min(5, 2), the second twin
    # shaped rewards (raw - 1 per step): -4 then 0; G = [-4 + 0.5 * 0, 0] -> mean -2
    assert s["eval/mc_return"] == pytest.approx(-2.0)
    # worker 0's log pi: -1 then -2; tail alpha * mean(-log pi) / (1 - gamma) = 0.5 * 1.5 / 0.5
    tail = 1.5
    gs1 = 0.0 + 0.5 * tail
    gs0 = -4.0 + 0.5 * (gs1 + 0.5 * 2.0)
    assert s["eval/entropy_tail"] == pytest.approx(tail)
    assert s["eval/soft_return_success"] == pytest.approx((gs0 + gs1) / 2)
    assert s["eval/q_bias_success"] == pytest.approx(2.0 - (gs0 + gs1) / 2)


def test_no_tail_where_success_ends_the_training_episode():
    check = ValueCheck(
        _Policy([]), _ConstCritic([0.0]), 0.5, 0.9, RewardShaping(), success_tail=False
    )
    ep = {"r": np.array([-4.0, 0.0]), "logp": np.array([-1.0, -2.0]), "success": True}
    _, gs = check.returns(ep)
    assert gs[-1] == 0.0 and gs[0] == pytest.approx(-4.0 + 0.9 * 0.5 * 2.0)


def test_an_empty_check_reports_nan_and_a_mean_action_policy_is_refused():
    check = ValueCheck(_Policy([]), _ConstCritic([0.0]), 0.1, 0.99, RewardShaping())
    assert all(math.isnan(v) for v in check.summary().values())
    gen = LinearGenerator(np.eye(4), obs_dim=3, horizon=2, action_dim=2)
    sac = SAC(ObservationSpec.state(3), 4, 1.5, TINY, seed=0)
    policy = SteeringPolicy.seeded(sac.actor, LatentMap(gen, None, 1.5), seed=0, deterministic=True)
    with pytest.raises(ValueError):
        ValueCheck(policy, sac.critic, 0.1, 0.99, RewardShaping())


def test_the_check_reads_the_real_critic_on_the_policys_own_samples():
    gen = LinearGenerator(np.eye(4), obs_dim=3, horizon=2, action_dim=2)
    sac = SAC(ObservationSpec.state(3), 4, 1.5, TINY, seed=0)
    policy = SteeringPolicy.seeded(sac.actor, LatentMap(gen, None, 1.5), seed=0)
    check = ValueCheck(policy, sac.critic, 0.1, 0.99, RewardShaping())
    obs = np.random.default_rng(0).standard_normal((2, 3)).astype(np.float32)
    g = torch.Generator().manual_seed(0)
    g.set_state(policy.actor_rng.get_state())  # the sample the policy is about to draw
    chunk = check(obs)
    assert chunk.shape == (2, 2, 2)
    o, z, logp = policy.last
    # what was recorded is what was acted on: the chunk decodes from z (full latent: w = z) ...
    np.testing.assert_allclose(chunk, gen.decode(o, z).numpy(), atol=1e-6)
    # ... and z and log pi are the actor's own sample at obs
    z2, logp2 = sac.actor.sample(torch.as_tensor(obs), generator=g)
    torch.testing.assert_close(z, z2)
    torch.testing.assert_close(logp, logp2)
    expected = sac.critic(o, z).min(0).values.detach().numpy()
    np.testing.assert_allclose([check._q[0][0], check._q[1][0]], expected, rtol=1e-6)
