"""Networks for SAC: an MLP trunk and a stacked ensemble of critics (one batched matmul for all
critics instead of one call per critic; what measured fastest on CPU at 256 x 3)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pss.observation import ObservationSpec
from pss.rl.encoders import ObservationEncoder, ObsTensor
from pss.utils.nn import activation


def mlp(
    in_dim: int, hidden: Sequence[int], out_dim: int, act: str = "Tanh", layernorm: bool = True
) -> nn.Sequential:
    """``Linear -> [LayerNorm] -> act`` per hidden width, then a linear head (DSRL's trunk)."""
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers.append(nn.Linear(d, h))
        if layernorm:
            layers.append(nn.LayerNorm(h))
        layers.append(activation(act))
        d = h
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


class EnsembleLinear(nn.Module):
    """E independent linear layers applied as one ``baddbmm``: ``[E, B, in] -> [E, B, out]``."""

    def __init__(self, n: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(n, in_dim, out_dim))
        self.bias = nn.Parameter(torch.empty(n, 1, out_dim))
        bound = 1 / math.sqrt(in_dim)  # nn.Linear's default initialisation, per member
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: Tensor) -> Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class EnsembleLayerNorm(nn.Module):
    """LayerNorm with separate affine parameters per ensemble member.

    Each member goes through ``F.layer_norm`` with its own weight and bias (the fused affine
    kernel), the members split by ``unbind``. On the CPU this beats one plain normalization
    followed by ``* w + b`` and per-member ``x[e]`` selects (``python benchmarks/layernorm.py``).
    """

    def __init__(self, n: int, dim: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.ones(n, 1, dim))
        self.bias = nn.Parameter(torch.zeros(n, 1, dim))
        self.dim = dim

    def forward(self, x: Tensor) -> Tensor:
        # unbind, not x[e]: the backward of each select zero-fills a gradient of the whole
        # ensemble's shape and sums them, where unbind's backward is one stack
        n = x.shape[0]
        ws = self.weight.view(n, self.dim).unbind(0)
        bs = self.bias.view(n, self.dim).unbind(0)
        return torch.stack(
            [
                F.layer_norm(xe, (self.dim,), w, b)
                for xe, w, b in zip(x.unbind(0), ws, bs, strict=True)
            ]
        )


class EnsembleCritic(nn.Module):
    """``Q_i(s, a)`` for i < n: ``(obs [B, o], act [B, a]) -> [n, B]``."""

    def __init__(
        self,
        obs_spec: ObservationSpec,
        act_dim: int,
        hidden: Sequence[int],
        n: int = 2,
        act: str = "Tanh",
        layernorm: bool = True,
        encoder: ObservationEncoder | None = None,
    ) -> None:
        super().__init__()
        self.encoder = encoder if encoder is not None else ObservationEncoder(obs_spec)
        layers: list[nn.Module] = []
        d = self.encoder.out_dim + act_dim
        for h in hidden:
            layers.append(EnsembleLinear(n, d, h))
            if layernorm:
                layers.append(EnsembleLayerNorm(n, h))
            layers.append(activation(act))
            d = h
        layers.append(EnsembleLinear(n, d, 1))
        self.net = nn.Sequential(*layers)
        self.n = n

    def forward(self, obs: ObsTensor, act: Tensor, encoded: bool = False) -> Tensor:
        """``encoded``: ``obs`` is already the encoder's output ``[B, encoder.out_dim]``."""
        x = torch.cat([obs if encoded else self.encoder(obs), act], dim=-1)
        x = x.unsqueeze(0).expand(self.n, *x.shape)
        return self.net(x).squeeze(-1)


class SquashedGaussianActor(nn.Module):
    """``pi(a|s)``: Gaussian in an unbounded space, squashed by tanh into the unit box, scaled to
    ``[-bound, bound]``; log-probabilities are those of the unit-box action (see :meth:`sample`)."""

    def __init__(
        self,
        obs_spec: ObservationSpec,
        act_dim: int,
        hidden: Sequence[int],
        bound: float,
        act: str = "Tanh",
        layernorm: bool = True,
        log_std_range: tuple[float, float] = (-5.0, 2.0),
        init_log_std: float | None = None,
        encoder: ObservationEncoder | None = None,
    ) -> None:
        super().__init__()
        self.encoder = encoder if encoder is not None else ObservationEncoder(obs_spec)
        self.trunk = mlp(self.encoder.out_dim, hidden, 2 * act_dim, act, layernorm)
        self.act_dim = act_dim
        self.bound = float(bound)
        self.log_std_min, self.log_std_max = log_std_range
        if init_log_std is not None:
            # Start the std head at init_log_std: bias = atanh of its place in the range, small weights.
            lo, hi = log_std_range
            frac = min(max((init_log_std - lo) / (hi - lo), 1e-3), 1 - 1e-3)
            head = self.trunk[-1]
            with torch.no_grad():
                head.weight[act_dim:].mul_(0.01)
                head.bias[act_dim:].fill_(math.atanh(2 * frac - 1))

    def dist_params(self, obs: ObsTensor, encoded: bool = False) -> tuple[Tensor, Tensor]:
        mean, raw = self.trunk(obs if encoded else self.encoder(obs)).chunk(2, dim=-1)
        # Smoothly map into [log_std_min, log_std_max] (no hard clamp: gradients everywhere).
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (
            torch.tanh(raw) + 1
        )
        return mean, log_std

    def sample(
        self,
        obs: ObsTensor,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
        eps: Tensor | None = None,
        encoded: bool = False,
    ) -> tuple[Tensor, Tensor]:
        """``(action [B, a] in [-bound, bound], log_prob [B])``.

        The log-density is that of the *unit-box* action ``tanh(u) in [-1, 1]^a`` (Gaussian plus
        the tanh Jacobian), as in SB3 and so DSRL: the action is rescaled to the bound only
        afterwards. Adding the scale's Jacobian ``a log(bound)`` would move "target entropy 0" by
        ``a log(bound)`` nats, 11.4 for full latent (a = 28) but 3.2 for PSS (a = 8) at bound 1.5,
        and tilt the comparison (docs/learning.md).

        ``eps`` (standard normal, ``[B, a]``) may be drawn by the caller: the learner draws all of
        an update call's noise at once, which keeps the compiled update free of RNG state.
        """
        action, logp, _, _ = self.sample_stats(obs, deterministic, generator, eps, encoded)
        return action, logp

    def sample_stats(
        self,
        obs: ObsTensor,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
        eps: Tensor | None = None,
        encoded: bool = False,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """:meth:`sample` plus the Gaussian's ``mean [B, a]`` and ``log_std [B, a]`` before the
        squash (what the update's diagnostics read: saturation and spread). ``encoded``: ``obs``
        is already the encoder's output."""
        mean, log_std = self.dist_params(obs, encoded)
        if deterministic:
            u = mean
        else:
            if eps is None:
                eps = torch.randn(
                    mean.shape, generator=generator, device=mean.device, dtype=mean.dtype
                )
            u = mean + log_std.exp() * eps
        # log N(u; mean, std), then the change of variables x = tanh(u) into the unit box
        logp = (
            -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
        ).sum(-1)
        # log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), numerically stable
        logp = logp - (2 * (math.log(2) - u - F.softplus(-2 * u))).sum(-1)
        return self.bound * torch.tanh(u), logp, mean, log_std
