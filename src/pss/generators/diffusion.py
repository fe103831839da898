"""DDPM epsilon-prediction training and deterministic DDIM sampling, as in DPPO.

Mirrors ``model/diffusion/diffusion.py`` and ``sampling.py`` of irom-lab/dppo:

* cosine beta schedule (s = 0.008) built from ``linspace(0, T+1, T+1)``, betas clipped to
  [0, 0.999], cumulative products in float32;
* DDIM with eta = 0 and "leading" spacing ``t_k = k * (T // K)``, run from the largest down
  (T = 20, K = 8 starts at t = 14: the noise enters at a partially noised level);
* at every step the predicted x0 is clamped to [-1, 1] and epsilon is recomputed from it::

      x0 = clamp((x - sqrt(1 - a) eps) / sqrt(a)),   eps = (x - sqrt(a) x0) / sqrt(1 - a)
      x  = sqrt(a_prev) x0 + sqrt(1 - a_prev) eps

  with ``a = alphas_cumprod[t_k]``, ``a_prev = alphas_cumprod[t_{k+1}]`` (1 after the last step),
  so the last step returns the clamped x0.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from pss.errors import ConfigError
from pss.generators.policy import MLPGenerator


def cosine_beta_schedule(timesteps: int, s: float = 0.008) -> Tensor:
    """DPPO's cosine schedule: betas ``[T]`` (float32)."""
    steps = timesteps + 1
    x = np.linspace(0, steps, steps)
    ac = np.cos(((x / steps) + s) / (1 + s) * np.pi * 0.5) ** 2
    ac = ac / ac[0]
    betas = 1 - (ac[1:] / ac[:-1])
    return torch.tensor(np.clip(betas, 0, 0.999), dtype=torch.float32)


def alphas_cumprod(timesteps: int) -> Tensor:
    """``prod_{s<=t} (1 - beta_s)`` in float32, ``[T]``."""
    return torch.cumprod(1.0 - cosine_beta_schedule(timesteps), dim=0)


def ddim_timesteps(timesteps: int, ddim_steps: int) -> Tensor:
    """Leading spacing, largest first: ``[K]`` int64, e.g. T=20, K=8 -> 14, 12, ..., 0."""
    if not 1 <= ddim_steps <= timesteps:
        raise ConfigError(
            f"ddim_steps must be in [1, denoising_steps={timesteps}], got {ddim_steps}"
        )
    return torch.flip(torch.arange(ddim_steps) * (timesteps // ddim_steps), [0])


class DiffusionGenerator(MLPGenerator):
    """DPPO diffusion policy sampled with deterministic DDIM (paper Sec. IV-A)."""

    family = "diffusion"

    def _setup(self) -> None:
        s = self.config.sampler
        T, K = s.denoising_steps, s.ddim_steps
        ac = alphas_cumprod(T)
        t = ddim_timesteps(T, K)
        alpha = ac[t].to(torch.float32)
        prev = torch.cat([ac[t[1:]], torch.ones(1)]).to(torch.float32)
        # Python floats of the exact float32 values DPPO uses (sqrt taken in float32).
        self._ddim_t = t
        self._sqrt_a = alpha.sqrt().tolist()
        self._sqrt_1ma = (1.0 - alpha).sqrt().tolist()
        self._sqrt_prev = prev.sqrt().tolist()
        self._sqrt_1mprev = (1.0 - prev).sqrt().tolist()
        self._times = t.to(self.device, torch.float32)
        ac_dev = ac.to(self.device)
        self._train_sqrt_ac = ac_dev.sqrt()
        self._train_sqrt_1mac = (1.0 - ac_dev).sqrt()

    @property
    def ddim_t(self) -> Tensor:
        return self._ddim_t.clone()

    def _decode(self, obs: Tensor, noise: Tensor) -> Tensor:
        net = self.network
        clip = self.config.sampler.denoised_clip
        prep = net.prepare(obs, self._times)
        x = noise
        for k in range(len(self._sqrt_a)):
            eps = net.step(x, k, prep)
            x0 = ((x - self._sqrt_1ma[k] * eps) / self._sqrt_a[k]).clamp_(-clip, clip)
            eps = (x - self._sqrt_a[k] * x0) / self._sqrt_1ma[k]
            x = self._sqrt_prev[k] * x0 + self._sqrt_1mprev[k] * eps
        out_clip = self.config.sampler.clip
        return x.clamp_(-out_clip, out_clip).view(-1, self.horizon, self.action_dim)

    def first_step_eps(self, obs: Tensor, noise: Tensor) -> Tensor:
        """The network's epsilon at the first DDIM step, ``[B, H, A]`` (a diagnostic)."""
        o, w = obs.to(self.device), noise.to(self.device).reshape(len(obs), -1)
        with torch.no_grad():
            prep = self.network.prepare(o, self._times[:1])
            return self.network.step(w, 0, prep).view(-1, self.horizon, self.action_dim)

    def loss(
        self, actions: Tensor, obs: Tensor, generator: torch.Generator | None = None
    ) -> Tensor:
        """``E_{t, eps} || eps - eps_theta(sqrt(ac_t) x0 + sqrt(1 - ac_t) eps, t, s) ||^2``."""
        b = actions.shape[0]
        T = self.config.sampler.denoising_steps
        t = torch.randint(0, T, (b,), device=actions.device, generator=generator)
        eps = torch.randn(actions.shape, device=actions.device, generator=generator)
        x_t = (
            self._train_sqrt_ac[t].view(b, 1, 1) * actions
            + self._train_sqrt_1mac[t].view(b, 1, 1) * eps
        )
        return F.mse_loss(self.network(x_t, t, obs), eps)
