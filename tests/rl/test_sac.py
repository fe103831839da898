"""SAC: the target applies gamma once per transition, it solves a small continuous task, and its
state round-trips; the replay buffer stores and restores exactly."""

import math

import numpy as np
import pytest
import torch

from pss.errors import PSSError
from pss.observation import ObservationSpec
from pss.rl import SAC, ReplayBuffer, SACConfig
from pss.rl.replay import Batch

SMALL = SACConfig(hidden=(64, 64), batch_size=64, init_temperature=0.1, target_entropy=None)


def _constant_target_critic(sac, value: float) -> None:
    """Target critics output `value` and `value + 2` (the min target must take `value`); the
    critic outputs 0."""
    with torch.no_grad():
        for p in sac.critic_target.parameters():
            p.zero_()
        sac.critic_target.net[-1].bias[0].fill_(value)
        sac.critic_target.net[-1].bias[1].fill_(value + 2.0)
        for p in sac.critic.parameters():
            p.zero_()


def test_critic_target_subtracts_the_entropy_term_by_default():
    """The default backup: y = r + gamma (1 - d) (min Q_targ(s', a') - alpha log pi(a'|s'))."""
    cfg = SACConfig(hidden=(8,), gamma=0.9, init_temperature=0.5)
    assert cfg.backup_entropy
    sac = SAC(ObservationSpec.state(3), 2, 1.5, cfg, seed=0)
    _constant_target_critic(sac, 5.0)
    b = Batch(
        torch.zeros(4, 3),
        torch.zeros(4, 2),
        torch.tensor([1.0, 2.0, 3.0, -4.0]),
        torch.randn(4, 3, generator=torch.Generator().manual_seed(0)),
        torch.tensor([0.0, 0.0, 1.0, 1.0]),
    )
    # the update draws all its actor noise from sac.rng at once, [U, 2, B, a], a' first:
    # replay that draw on a copy of the stream
    g = torch.Generator().manual_seed(0)
    g.set_state(sac.rng.get_state())
    with torch.no_grad():
        eps = torch.randn((1, 2, 4, 2), generator=g)
        _, logp2 = sac.actor.sample(b.next_obs, eps=eps[0, 0])
    y = b.reward + 0.9 * (1 - b.done) * (5.0 - 0.5 * logp2)
    assert float(logp2.abs().min()) > 0.05  # the entropy term matters here
    target_before = [p.clone() for p in sac.critic_target.parameters()]
    m = sac.update(b)
    assert m["target_q"] == pytest.approx(float(y.mean()), abs=1e-5)
    assert m["critic_loss"] == pytest.approx(2 * float((y**2).mean()), abs=1e-4)
    # Polyak averaging: target <- (1 - tau) target + tau critic (after the critic's step)
    for old, new, c in zip(
        target_before, sac.critic_target.parameters(), sac.critic.parameters(), strict=True
    ):
        torch.testing.assert_close(
            new, (1 - cfg.tau) * old + cfg.tau * c.detach(), atol=1e-6, rtol=0
        )


def test_critic_target_discounts_once_and_ignores_bootstrap_at_termination():
    sac = SAC(
        ObservationSpec.state(3),
        2,
        1.0,
        SACConfig(hidden=(8,), gamma=0.9, backup_entropy=False),
        seed=0,
    )
    _constant_target_critic(sac, 5.0)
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
    sac = SAC(ObservationSpec.state(2), 2, 1.0, SMALL, seed=0)
    rb = ReplayBuffer(20000, ObservationSpec.state(2), 2)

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
    rb = ReplayBuffer(1000, ObservationSpec.state(3), 2)
    rng = np.random.default_rng(1)
    rb.add(
        rng.normal(size=(500, 3)),
        rng.uniform(-1, 1, (500, 2)),
        rng.normal(size=500),
        rng.normal(size=(500, 3)),
        np.zeros(500),
    )
    a = SAC(ObservationSpec.state(3), 2, 1.5, SMALL, seed=3)
    a.update(rb.sample(5, 32, a.rng))
    b = SAC(ObservationSpec.state(3), 2, 1.5, SMALL, seed=99)
    b.load_state_dict(a.state_dict())
    ma = a.update(rb.sample(5, 32, a.rng))
    mb = b.update(rb.sample(5, 32, b.rng))
    assert ma == mb
    obs = torch.zeros(4, 3)
    np.testing.assert_array_equal(a.act(obs, deterministic=True), b.act(obs, deterministic=True))


def test_replay_ring_buffer_and_save_load(tmp_path):
    rb = ReplayBuffer(5, ObservationSpec.state(2), 1)
    for i in range(7):
        rb.add(np.full((1, 2), i), np.full((1, 1), i), [i], np.full((1, 2), i + 1), [i % 2])
    assert len(rb) == 5 and sorted(rb.reward.tolist()) == [2, 3, 4, 5, 6]
    rb.save(tmp_path / "r.npz")
    rb2 = ReplayBuffer(5, ObservationSpec.state(2), 1)
    rb2.load(tmp_path / "r.npz")
    for name in ("action", "reward", "done"):
        assert torch.equal(getattr(rb, name), getattr(rb2, name)), name
    for name in ("obs", "next_obs"):
        assert torch.equal(getattr(rb, name)["state"], getattr(rb2, name)["state"]), name
    assert rb2.ptr == rb.ptr and rb2.size == 5
    assert torch.equal(rb2.obs["state"][:, 0], rb2.reward) and torch.equal(
        rb2.next_obs["state"][:, 0], rb2.reward + 1
    )


def _unit_box_samples(sac, n, seed=0):
    """Actions of the actor's own ``sample()`` mapped back to the unit box, with its log pi."""
    with torch.no_grad():
        a, logp = sac.actor.sample(
            torch.zeros(n, sac.obs_spec.vector_dim), generator=torch.Generator().manual_seed(seed)
        )
    return a / sac.bound, logp


def test_sample_log_prob_is_a_density_of_the_unit_box_action():
    """exp(log pi) of the actor's own samples integrates to 1 over x = a / bound in [-1, 1] and
    matches their histogram: the density lives in the unit box (SB3/DSRL), not in [-b, b]."""
    sac = SAC(ObservationSpec.state(2), 1, 1.5, SMALL, seed=0)
    with torch.no_grad():  # a non-trivial distribution: mean 0.4, std exp(-0.3)
        head = sac.actor.trunk[-1]
        head.weight.zero_()
        head.bias[0] = 0.4
        lo, hi = sac.actor.log_std_min, sac.actor.log_std_max
        head.bias[1] = math.atanh(2 * (-0.3 - lo) / (hi - lo) - 1)
    x, logp = _unit_box_samples(sac, 400_000)
    assert x.abs().max() <= 1.0
    order = torch.argsort(x[:, 0])
    xs, dens = x[order, 0].double(), logp[order].double().exp()
    assert abs(float(torch.trapezoid(dens, xs)) - 1.0) < 5e-3
    # the histogram of the samples agrees with exp(log pi) bin by bin
    edges = torch.linspace(-0.9, 0.9, 19)
    hist = torch.histogram(x[:, 0].double(), edges.double()).hist / (len(x) * (edges[1] - edges[0]))
    centre = 0.5 * (edges[1:] + edges[:-1])
    u = torch.atanh(centre)
    std = math.exp(-0.3)
    closed = (
        torch.exp(-0.5 * ((u - 0.4) / std) ** 2) / (std * math.sqrt(2 * math.pi)) / (1 - centre**2)
    )
    torch.testing.assert_close(hist.float(), closed.float(), atol=0.03, rtol=0.03)


def test_log_prob_matches_sb3_squashed_gaussian():
    dist_mod = pytest.importorskip(
        "stable_baselines3.common.distributions", reason="needs the dev extra (stable-baselines3)"
    )
    sac = SAC(ObservationSpec.state(3), 5, 1.5, SMALL, seed=4)
    obs = torch.randn(64, 3)
    with torch.no_grad():
        mean, log_std = sac.actor.dist_params(obs)
        a, logp = sac.actor.sample(obs, generator=torch.Generator().manual_seed(1))
    x = a / 1.5  # the unit-box action SB3 scores
    u = torch.atanh(x.clamp(-1 + 1e-6, 1 - 1e-6))
    d = dist_mod.SquashedDiagGaussianDistribution(5)
    d.proba_distribution(mean, log_std)
    ref = d.log_prob(x, gaussian_actions=u)
    keep = x.abs().max(-1).values < 0.99  # SB3 adds 1e-6 inside log(1 - x^2)
    assert keep.sum() > 40
    torch.testing.assert_close(logp[keep], ref[keep], atol=2e-3, rtol=0)


def _tanh_gaussian_entropy(std: float) -> float:
    """Entropy of tanh(N(0, std^2)) in nats, by quadrature: H(u) + E log(1 - tanh(u)^2)."""
    u = np.linspace(-12 * std, 12 * std, 200_001)
    pdf = np.exp(-0.5 * (u / std) ** 2) / (std * np.sqrt(2 * np.pi))
    log_jac = 2 * (np.log(2) - u - np.logaddexp(0, -2 * u))
    return 0.5 * np.log(2 * np.pi * np.e * std**2) + np.trapz(pdf * log_jac, u)


@pytest.mark.parametrize("bound", [1.0, 1.5])
def test_entropy_per_coordinate_is_the_same_at_every_width_and_bound(bound):
    """Full latent (a = 28) and PSS (a = 8) with the same per-coordinate distribution get the same
    per-coordinate entropy, so target entropy 0 pulls on each coordinate alike; and it does not
    depend on the bound (a scale Jacobian would add log(bound) per coordinate)."""
    expected = _tanh_gaussian_entropy(1.0)
    for width in (8, 28):
        sac = SAC(
            ObservationSpec.state(4),
            width,
            bound,
            SACConfig(hidden=(16,), init_log_std=0.0),
            seed=width,
        )
        with torch.no_grad():
            head = sac.actor.trunk[-1]
            head.weight.zero_()
            head.bias[:width] = 0.0  # mean 0; log std stays at init_log_std = 0 (std 1)
        h = sac.entropy_estimate(torch.zeros(4096, 4), samples=8)
        assert h / width == pytest.approx(expected, abs=0.01), (width, bound)
        # the temperature follows the sign of H - target: H (unit box) is above 0 here, so
        # log alpha goes down; Adam's first step moves it by exactly alpha_lr
        before = float(sac.log_alpha)
        b = Batch(
            torch.zeros(256, 4),
            torch.zeros(256, width),
            torch.zeros(256),
            torch.zeros(256, 4),
            torch.ones(256),
        )
        sac.update(b)
        assert float(sac.log_alpha) - before == pytest.approx(-sac.cfg.alpha_lr, rel=1e-3)


@pytest.mark.slow
def test_compiled_update_matches_the_eager_one_over_50_steps():
    """torch.compile of the gradient step computes the same losses (float tolerance) as the eager
    step from the same state and the same batches, step after step for 50 updates."""
    import dataclasses

    cfg = SACConfig(hidden=(64, 64), batch_size=64)
    eager = SAC(ObservationSpec.state(10), 3, 1.5, dataclasses.replace(cfg, compile="off"), seed=0)
    comp = SAC(ObservationSpec.state(10), 3, 1.5, dataclasses.replace(cfg, compile="on"), seed=0)
    assert comp.compiled and not eager.compiled
    rb = ReplayBuffer(5000, ObservationSpec.state(10), 3)
    rng = np.random.default_rng(0)
    rb.add(
        rng.normal(size=(5000, 10)),
        rng.uniform(-1.5, 1.5, (5000, 3)),
        rng.normal(size=5000),
        rng.normal(size=(5000, 10)),
        rng.random(5000) < 0.05,
    )
    batches = rb.sample(50, 64, torch.Generator().manual_seed(3))
    for i in range(50):
        me, mc = eager.update(batches[i]), comp.update(batches[i])
        for k in me:
            assert mc[k] == pytest.approx(me[k], rel=1e-4, abs=1e-5), (i, k)
    for k, v in eager.actor.state_dict().items():
        torch.testing.assert_close(comp.actor.state_dict()[k], v, atol=1e-4, rtol=1e-4)


def test_update_reads_the_metrics_back_once_per_call(monkeypatch):
    """No host synchronisation inside update(U batches): one .tolist() at the end, no .item()
    or float() of a tensor per gradient step."""
    sac = SAC(ObservationSpec.state(3), 2, 1.0, SMALL, seed=0)
    rb = ReplayBuffer(1000, ObservationSpec.state(3), 2)
    rng = np.random.default_rng(1)
    rb.add(
        rng.normal(size=(500, 3)),
        rng.uniform(-1, 1, (500, 2)),
        rng.normal(size=500),
        rng.normal(size=(500, 3)),
        np.zeros(500),
    )
    calls = {"item": 0, "tolist": 0, "float": 0}
    real_item, real_tolist, real_float = (
        torch.Tensor.item,
        torch.Tensor.tolist,
        torch.Tensor.__float__,
    )

    def count(name, fn):
        def f(self, *a, **k):
            calls[name] += 1
            return fn(self, *a, **k)

        return f

    monkeypatch.setattr(torch.Tensor, "item", count("item", real_item))
    monkeypatch.setattr(torch.Tensor, "tolist", count("tolist", real_tolist))
    monkeypatch.setattr(torch.Tensor, "__float__", count("float", real_float))
    m = sac.update(rb.sample(25, 32, sac.rng))
    assert calls == {"item": 0, "tolist": 1, "float": 0} and sac.updates == 25
    assert set(m) == set(SAC.METRICS)


def test_ensemble_layernorm_is_one_layernorm_per_member_with_its_own_affine():
    """Values and gradients equal n independent nn.LayerNorm's (each with its own weight/bias)."""
    from pss.rl.networks import EnsembleLayerNorm

    torch.manual_seed(0)
    n, b, d = 3, 5, 7
    ens = EnsembleLayerNorm(n, d)
    assert (ens.weight == 1).all() and (ens.bias == 0).all()  # nn.LayerNorm's initial affine
    with torch.no_grad():
        ens.weight.normal_()
        ens.bias.normal_()
    refs = [torch.nn.LayerNorm(d) for _ in range(n)]
    for e, ref in enumerate(refs):
        with torch.no_grad():
            ref.weight.copy_(ens.weight[e, 0])
            ref.bias.copy_(ens.bias[e, 0])
    x = torch.randn(n, b, d, requires_grad=True)
    xr = x.detach().clone().requires_grad_(True)
    g = torch.randn(n, b, d)
    y = ens(x)
    yr = torch.stack([refs[e](xr[e]) for e in range(n)])
    torch.testing.assert_close(y, yr)
    y.backward(g)
    yr.backward(g)
    torch.testing.assert_close(x.grad, xr.grad)
    for e in range(n):
        torch.testing.assert_close(ens.weight.grad[e, 0], refs[e].weight.grad)
        torch.testing.assert_close(ens.bias.grad[e, 0], refs[e].bias.grad)
    # members do not share: a different weight for member 0 changes member 0 only
    with torch.no_grad():
        ens.weight[0] += 1.0
    y2 = ens(x.detach())
    assert not torch.allclose(y2[0], y[0].detach())
    torch.testing.assert_close(y2[1:], y[1:].detach())


def test_target_entropy_per_dimension_scales_with_the_actor_width():
    """+1/2 nat per dimension is +4 for PSS's k = 8 and +14 for a D = 28 full latent; a total
    given beside it is refused in one line, and neither means SB3's -act_dim."""
    from pss.rl.sac import target_entropy_for

    per_dim = SACConfig(target_entropy=None, target_entropy_per_dim=0.5)
    assert target_entropy_for(per_dim, 8) == 4.0 and target_entropy_for(per_dim, 28) == 14.0
    small = SACConfig(hidden=(8,), target_entropy=None, target_entropy_per_dim=0.5)
    assert SAC(ObservationSpec.state(5), 8, 1.0, small, seed=0).target_entropy == 4.0
    assert target_entropy_for(SACConfig(target_entropy=None), 8) == -8.0
    assert target_entropy_for(SACConfig(target_entropy=-2.0), 8) == -2.0
    with pytest.raises(PSSError, match="sac.target_entropy_per_dim") as e:
        SACConfig(target_entropy=0.0, target_entropy_per_dim=0.5).validate()
    assert "\n" not in str(e.value)
    # the temperature's update uses it: per dimension 0.5 at k = 8 steps alpha exactly as a
    # total of 4 does, and not as a total of 0
    obs = ObservationSpec.state(5)

    def alpha_after(cfg):
        sac = SAC(obs, 8, 1.0, cfg, seed=0)
        rb = ReplayBuffer(100, obs, 8)
        g = np.random.default_rng(0)
        rb.add(g.normal(size=(64, 5)), g.uniform(-1, 1, (64, 8)), g.normal(size=64),
               g.normal(size=(64, 5)), np.zeros(64))  # fmt: skip
        sac.update(rb.sample(2, 16, torch.Generator().manual_seed(0)))
        return float(sac.log_alpha)

    base = dict(hidden=(8,), batch_size=16)
    per = alpha_after(SACConfig(**base, target_entropy=None, target_entropy_per_dim=0.5))
    assert per == alpha_after(SACConfig(**base, target_entropy=4.0))
    assert per != alpha_after(SACConfig(**base, target_entropy=0.0))
