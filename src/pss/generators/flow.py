"""Flow matching on the DPPO backbone (paper Sec. III-A and Table I).

Linear path ``x_tau = (1 - tau) w + tau a`` from noise (tau = 0) to action (tau = 1), velocity
target ``v = a - w``, fixed-step Euler integration with K steps, output clamped to [-1, 1].
Training times ``tau = (0.999 - u) / 0.999`` with ``u ~ Beta(1.5, 1)``, without clipping: the
support reaches about -0.001 and about 0.15 % of samples fall below 0 (``1 - 0.999^1.5``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from pss.errors import ConfigError
from pss.generators.policy import MLPGenerator


def sample_flow_times(n: int, generator: torch.Generator | None = None, device=None) -> Tensor:
    """``[n]`` training times ``(0.999 - u) / 0.999``, ``u ~ Beta(1.5, 1)``.

    Beta(1.5, 1) has CDF ``u^1.5``, so ``u = U^(2/3)`` with ``U ~ Uniform(0, 1)`` (inverse CDF,
    which lets a ``torch.Generator`` make the draw reproducible).
    """
    uni = torch.rand(n, generator=generator, device=device)
    u = uni.pow(2.0 / 3.0)
    return (0.999 - u) / 0.999


class FlowGenerator(MLPGenerator):
    """Flow-matching policy integrated with fixed-step Euler."""

    family = "flow"

    def _setup(self) -> None:
        s = self.config.sampler
        k = s.flow_steps
        if k < 1:
            raise ConfigError(f"flow_steps must be >= 1, got {k}")
        self._dt = 1.0 / k
        self._times = torch.arange(k, dtype=torch.float32, device=self.device) * (
            s.flow_time_scale / k
        )

    def _decode(self, obs: Tensor, noise: Tensor) -> Tensor:
        net = self.network
        prep = net.prepare(obs, self._times)
        x = noise
        for k in range(self._times.shape[0]):
            x = x + self._dt * net.step(x, k, prep)
        clip = self.config.sampler.clip
        return x.clamp_(-clip, clip).view(-1, self.horizon, self.action_dim)

    def loss(
        self, actions: Tensor, obs: Tensor, generator: torch.Generator | None = None
    ) -> Tensor:
        """``E || v_theta(x_tau, tau, s) - (a - w) ||^2`` on the linear path."""
        b = actions.shape[0]
        tau = sample_flow_times(b, generator, actions.device)
        w = torch.randn(actions.shape, device=actions.device, generator=generator)
        tt = tau.view(b, 1, 1)
        x_tau = (1.0 - tt) * w + tt * actions
        v = self.network(x_tau, tau * self.config.sampler.flow_time_scale, obs)
        return F.mse_loss(v, actions - w)
