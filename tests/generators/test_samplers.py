"""Closed-form checks of the DDIM and Euler samplers, determinism, clamping and input errors."""

import math

import numpy as np
import pytest
import torch

from pss.generators import (
    BackboneConfig,
    GeneratorConfig,
    GeneratorInputError,
    SamplerConfig,
    alphas_cumprod,
    ddim_timesteps,
    make_generator,
    sample_flow_times,
)
from pss.generators.mlp import Prepared

SMALL = BackboneConfig(obs_dim=5, horizon=4, action_dim=3, time_dim=8, mlp_dims=(32, 32, 32))


class Oracle(torch.nn.Module):
    """Replace the backbone's step by a closed-form function ``fn(x_flat, k, obs)``."""

    def __init__(self, net, fn):
        super().__init__()
        self.inner = net
        self.fn = fn

    def prepare(self, state, times):
        self._obs, self._times = state, times
        return Prepared(state_bias=state, time_bias=times)

    def step(self, x, k, prep):
        return self.fn(x, k, self._obs, self._times[k])


def gen_of(family, fn=None, **sampler):
    g = make_generator(
        GeneratorConfig(family=family, backbone=SMALL, sampler=SamplerConfig(**sampler))
    )
    if fn is not None:
        g.network = Oracle(g.network, fn)
    return g


def test_ddim_leading_spacing_t20_starts_at_14():
    assert ddim_timesteps(20, 8).tolist() == [14, 12, 10, 8, 6, 4, 2, 0]
    assert ddim_timesteps(100, 8).tolist() == [84, 72, 60, 48, 36, 24, 12, 0]


def test_ddim_zero_eps_returns_clamped_scaled_noise():
    # With eps == 0 every step keeps x0 = x_t0 / sqrt(abar_t0); clamped coordinates stay clamped
    # because the recomputed eps has the sign of the excess. Output: clamp(x_t0 / sqrt(abar_t0)).
    g = gen_of("diffusion", lambda x, k, o, t: torch.zeros_like(x), denoising_steps=20)
    w = torch.randn(64, 12, generator=torch.Generator().manual_seed(0)) * 1.5
    out = g.decode(torch.zeros(64, 5), w).reshape(64, 12)
    a0 = float(alphas_cumprod(20)[14])
    expected = (w / math.sqrt(a0)).clamp(-1, 1)
    assert (expected.abs() == 1).any() and (expected.abs() < 1).any()  # both regimes exercised
    torch.testing.assert_close(out, expected, atol=1e-6, rtol=0)


def test_ddim_ideal_denoiser_recovers_the_target():
    # eps(x, t) = (x - sqrt(abar_t) x*) / sqrt(1 - abar_t) is the exact noise for a point mass at x*.
    ac = alphas_cumprod(20)
    target = torch.linspace(-0.9, 0.9, 12)

    def eps(x, k, o, t):
        a = ac[int(t)]
        return (x - a.sqrt() * target) / (1 - a).sqrt()

    g = gen_of("diffusion", eps)
    out = g.decode(torch.zeros(8, 5), torch.randn(8, 12)).reshape(8, 12)
    torch.testing.assert_close(out, target.expand(8, 12), atol=1e-5, rtol=0)


def test_euler_constant_velocity_is_exact():
    c = torch.linspace(-0.5, 0.5, 12)
    g = gen_of("flow", lambda x, k, o, t: c.expand_as(x))
    w = torch.randn(16, 12) * 0.3
    out = g.decode(torch.zeros(16, 5), w).reshape(16, 12)
    torch.testing.assert_close(out, (w + c).clamp(-1, 1), atol=1e-6, rtol=0)


def test_euler_steps_at_every_time():
    """x_{i+1} = x_i + dt v(x_i, tau_i) with tau_i = i / 8, checked at every step: a velocity
    that depends on time makes the sum wrong if any step uses the wrong time or step size."""
    c = torch.linspace(-0.5, 0.5, 12)
    calls = []

    def v(x, k, o, t):
        calls.append((k, float(t), x.clone()))
        return c * 2 * float(t) + 0.1 * x  # depends on the time and on the state

    g = gen_of("flow", v)
    w = torch.randn(3, 12, generator=torch.Generator().manual_seed(0)) * 0.2
    out = g.decode(torch.zeros(3, 5), w).reshape(3, 12)
    assert [k for k, _, _ in calls] == list(range(8))
    assert [t for _, t, _ in calls] == pytest.approx([i / 8 for i in range(8)])
    x = w.clone()
    for i, (_, _, seen) in enumerate(calls):
        torch.testing.assert_close(seen, x, atol=1e-6, rtol=0)  # the state handed to step i
        x = x + (1 / 8) * (c * 2 * (i / 8) + 0.1 * x)
    torch.testing.assert_close(out, x.clamp(-1, 1), atol=1e-6, rtol=0)


def test_euler_point_mass_velocity_reaches_target():
    # On the linear path the optimal velocity (a - x_tau) / (1 - tau) is the constant a - w.
    target = torch.linspace(-0.8, 0.8, 12)
    g = gen_of("flow", lambda x, k, o, t: (target - x) / (1 - float(t)))
    out = g.decode(torch.zeros(4, 5), torch.randn(4, 12)).reshape(4, 12)
    torch.testing.assert_close(out, target.expand(4, 12), atol=1e-5, rtol=0)


def test_flow_times_follow_beta_1p5_1():
    t = sample_flow_times(400_000, torch.Generator().manual_seed(0))
    # u ~ Beta(1.5, 1): E[u] = 0.6, so E[t] = (0.999 - 0.6) / 0.999; P(t < 0) = 1 - 0.999**1.5.
    assert abs(float(t.mean()) - (0.999 - 0.6) / 0.999) < 2e-3
    frac_neg = float((t < 0).float().mean())
    assert abs(frac_neg - (1 - 0.999**1.5)) < 4e-4
    assert float(t.min()) >= -0.001 / 0.999 - 1e-7 and float(t.max()) <= 1.0


@pytest.mark.parametrize("family", ["diffusion", "flow"])
def test_decode_is_deterministic_batched_and_clamped(family):
    torch.manual_seed(0)
    g = make_generator(GeneratorConfig(family=family, backbone=SMALL))
    with torch.no_grad():  # large output weights so clamping is active
        last = g.network.mlp_mean.layers[-2]
        last.weight.mul_(50)
    obs, w = torch.randn(10, 5), torch.randn(10, 12)
    a, b = g.decode(obs, w), g.decode(obs, w)
    assert torch.equal(a, b)
    assert a.shape == (10, 4, 3) and a.abs().max() <= 1.0 and (a.abs() == 1).any()
    rows = torch.cat([g.decode(obs[i : i + 1], w[i : i + 1]) for i in range(10)])
    torch.testing.assert_close(rows, a, atol=1e-5, rtol=0)
    assert not a.requires_grad


@pytest.mark.parametrize("family", ["diffusion", "flow"])
def test_fast_path_equals_dppo_forward(family):
    torch.manual_seed(1)
    g = make_generator(GeneratorConfig(family=family, backbone=SMALL))
    obs, x = torch.randn(6, 5), torch.randn(6, 4, 3)
    times = torch.tensor([3.0, 0.25])
    prep = g.network.prepare(obs, times)
    for k in range(2):
        ref = g.network(x, times[k].expand(6), obs).reshape(6, -1)
        torch.testing.assert_close(
            g.network.step(x.reshape(6, -1), k, prep), ref, atol=1e-5, rtol=1e-5
        )


def test_sample_draws_prior_noise_reproducibly():
    g = make_generator(GeneratorConfig(backbone=SMALL))
    obs = torch.randn(3, 5)
    a, w = g.sample(obs, torch.Generator().manual_seed(5), return_noise=True)
    b = g.sample(obs, torch.Generator().manual_seed(5))
    assert torch.equal(a, b) and w.shape == (3, 12)
    torch.testing.assert_close(g.decode(obs, w), a)


@pytest.mark.parametrize(
    "obs,noise,match",
    [
        (torch.zeros(2, 4), torch.zeros(2, 12), r"'obs' must have shape \[B, 5\], got \[2, 4\]"),
        (
            torch.zeros(2, 5),
            torch.zeros(3, 12),
            r"'noise' must have shape \[2, 12\], got \[3, 12\]",
        ),
        (torch.zeros(2, 5), torch.zeros(2, 4, 3), r"'noise' must have shape \[2, 12\]"),
        (torch.zeros(5), torch.zeros(1, 12), r"'obs' must have shape"),
        (torch.zeros(2, 5, dtype=torch.int64), torch.zeros(2, 12), r"'obs' must be a floating"),
        (np.zeros((2, 5), np.int32), torch.zeros(2, 12), r"'obs' must be a floating array"),
        (torch.zeros(2, 5), torch.full((2, 12), float("nan")), r"'noise' contains NaN"),
        ([[0.0] * 5], torch.zeros(1, 12), r"'obs' must be a torch.Tensor or numpy array"),
    ],
)
def test_bad_inputs_raise_one_clear_error(obs, noise, match):
    g = make_generator(GeneratorConfig(backbone=SMALL))
    with pytest.raises(GeneratorInputError, match=match):
        g.decode(obs, noise)


def test_numpy_inputs_accepted():
    g = make_generator(GeneratorConfig(backbone=SMALL))
    out = g.decode(np.zeros((2, 5), np.float64), np.zeros((2, 12), np.float32))
    assert out.dtype == torch.float32 and out.shape == (2, 4, 3)
