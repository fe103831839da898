"""DPPO's ``DiffusionMLP`` backbone, module for module, so released checkpoints load strictly.

Mirrors ``model/diffusion/mlp_diffusion.py``, ``model/common/mlp.py`` and
``model/diffusion/modules.py`` of irom-lab/dppo. Parameter names after stripping DPPO's
``network.`` prefix::

    time_embedding.{1,3}.*                     sinusoid -> Linear(td, 2td) -> Mish -> Linear(2td, td)
    cond_mlp.moduleList.{i}.linear_1.*         optional observation encoder (Square)
    mlp_mean.layers.0.*                        Linear(in, h)
    mlp_mean.layers.{1..}.l1.* / .l2.*         pre-activation residual blocks
    mlp_mean.layers.{last}.*                   Linear(h, H*A)

Input of ``mlp_mean`` is ``cat[x_flat (H*A), time_emb (td), state or cond_mlp(state)]``.
Beyond DPPO's ``forward``, :meth:`DiffusionMLP.prepare` / :meth:`DiffusionMLP.step` split the
first linear layer by input block so a sampler evaluates the time embedding and the
observation encoder once per decode rather than once per denoising step (same arithmetic).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pss.errors import ConfigError
from pss.utils.nn import activation


class SinusoidalPosEmb(nn.Module):
    """``t [B] -> [B, dim]``: ``cat(sin(t f), cos(t f))``, ``f_i = exp(-i ln(10^4) / (dim/2 - 1))``."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        if dim < 4 or dim % 2:
            raise ConfigError(f"time embedding width must be an even number >= 4, got {dim}")
        self.dim = dim

    def forward(self, t: Tensor) -> Tensor:
        half = self.dim // 2
        scale = math.log(10000) / (half - 1)
        freqs = torch.exp(torch.arange(half, device=t.device) * -scale)
        arg = t.to(freqs.dtype)[..., None] * freqs
        return torch.cat((arg.sin(), arg.cos()), dim=-1)


class MLP(nn.Module):
    """DPPO's plain MLP: ``moduleList[i] = Sequential(linear_1, [norm_1], act_1)``."""

    def __init__(
        self,
        dims: Sequence[int],
        activation_type: str = "Tanh",
        out_activation_type: str = "Identity",
        use_layernorm: bool = False,
    ) -> None:
        super().__init__()
        self.moduleList = nn.ModuleList()
        n = len(dims) - 1
        for i in range(n):
            parts: list[tuple[str, nn.Module]] = [("linear_1", nn.Linear(dims[i], dims[i + 1]))]
            if i == n - 1:
                parts.append(("act_1", activation(out_activation_type)))
            else:
                if use_layernorm:
                    parts.append(("norm_1", nn.LayerNorm(dims[i + 1])))
                parts.append(("act_1", activation(activation_type)))
            self.moduleList.append(nn.Sequential(OrderedDict(parts)))

    def forward(self, x: Tensor) -> Tensor:
        for m in self.moduleList:
            x = m(x)
        return x


class TwoLayerPreActivationResNetLinear(nn.Module):
    """``x + l2(act(norm2(l1(act(norm1(x))))))`` (norms only with ``use_layernorm``)."""

    def __init__(self, hidden_dim: int, activation_type: str = "Mish", use_layernorm: bool = False):
        super().__init__()
        self.l1 = nn.Linear(hidden_dim, hidden_dim)
        self.l2 = nn.Linear(hidden_dim, hidden_dim)
        self.act = activation(activation_type)
        if use_layernorm:
            self.norm1 = nn.LayerNorm(hidden_dim, eps=1e-06)
            self.norm2 = nn.LayerNorm(hidden_dim, eps=1e-06)

    def forward(self, x: Tensor) -> Tensor:
        h = self.norm1(x) if hasattr(self, "norm1") else x
        h = self.l1(self.act(h))
        if hasattr(self, "norm2"):
            h = self.norm2(h)
        return x + self.l2(self.act(h))


class ResidualMLP(nn.Module):
    """``dims = [in, h, ..., h, out]``: Linear(in,h), (len(dims)-3)//2 residual blocks, Linear(h,out)."""

    def __init__(
        self,
        dims: Sequence[int],
        activation_type: str = "Mish",
        out_activation_type: str = "Identity",
        use_layernorm: bool = False,
    ) -> None:
        super().__init__()
        hidden = dims[1]
        n_hidden = len(dims) - 3
        if n_hidden % 2:
            raise ConfigError(
                f"ResidualMLP needs an odd number of hidden widths (1 + 2 per block), got mlp_dims={list(dims[1:-1])}"
            )
        if any(d != hidden for d in dims[1:-1]):
            raise ConfigError(f"ResidualMLP needs equal hidden widths, got {list(dims[1:-1])}")
        self.layers = nn.ModuleList([nn.Linear(dims[0], hidden)])
        self.layers.extend(
            TwoLayerPreActivationResNetLinear(hidden, activation_type, use_layernorm)
            for _ in range(1, n_hidden, 2)
        )
        self.layers.append(nn.Linear(hidden, dims[-1]))
        self.layers.append(activation(out_activation_type))

    def forward(self, x: Tensor) -> Tensor:
        for layer in self.layers:
            x = layer(x)
        return x


@dataclass(frozen=True)
class Prepared:
    """Per-decode constants of :meth:`DiffusionMLP.step`.

    state_bias: [B, h] first-layer contribution of the observation (plus the bias).
    time_bias: [K, h] first-layer contribution of each sampler step's time embedding.
    w_x: [H*A, h] the first layer's weight for the noisy chunk, transposed.
    """

    state_bias: Tensor
    time_bias: Tensor
    w_x: Tensor | None = None


class DiffusionMLP(nn.Module):
    """``(x [B, H, A], t [B], state [B, obs_dim]) -> [B, H, A]`` (ε for diffusion, velocity for flow)."""

    def __init__(
        self,
        action_dim: int,
        horizon_steps: int,
        cond_dim: int,
        time_dim: int = 16,
        mlp_dims: Sequence[int] = (256, 256),
        cond_mlp_dims: Sequence[int] | None = None,
        activation_type: str = "Mish",
        out_activation_type: str = "Identity",
        use_layernorm: bool = False,
        residual_style: bool = False,
    ) -> None:
        super().__init__()
        self.action_dim = action_dim
        self.horizon_steps = horizon_steps
        self.cond_dim = cond_dim
        self.time_dim = time_dim
        out_dim = action_dim * horizon_steps
        self.time_embedding = nn.Sequential(
            SinusoidalPosEmb(time_dim),
            nn.Linear(time_dim, time_dim * 2),
            nn.Mish(),
            nn.Linear(time_dim * 2, time_dim),
        )
        if cond_mlp_dims:
            self.cond_mlp = MLP([cond_dim, *cond_mlp_dims], activation_type, "Identity")
            feat_dim = cond_mlp_dims[-1]
        else:
            feat_dim = cond_dim
        body = ResidualMLP if residual_style else MLP
        self.mlp_mean = body(
            [out_dim + time_dim + feat_dim, *mlp_dims, out_dim],
            activation_type=activation_type,
            out_activation_type=out_activation_type,
            use_layernorm=use_layernorm,
        )
        self._residual = residual_style

    # ------------------------------------------------------------------ DPPO's forward
    def encode_state(self, state: Tensor) -> Tensor:
        """``[B, obs_dim] -> [B, feat]``: the optional ``cond_mlp`` observation encoder."""
        return self.cond_mlp(state) if hasattr(self, "cond_mlp") else state

    def forward(self, x: Tensor, time: Tensor, cond: Tensor | dict) -> Tensor:
        """DPPO's signature. ``cond`` is a ``[B, obs_dim]`` tensor or ``{"state": [B, To, Do]}``."""
        b, h, a = x.shape
        state = cond["state"] if isinstance(cond, dict) else cond
        feat = self.encode_state(state.reshape(b, -1))
        temb = self.time_embedding(time.reshape(b))
        out = self.mlp_mean(torch.cat([x.reshape(b, -1), temb, feat], dim=-1))
        return out.view(b, h, a)

    # ------------------------------------------------------------------ sampler fast path
    def _first_linear(self) -> nn.Linear:
        if self._residual:
            return self.mlp_mean.layers[0]
        return self.mlp_mean.moduleList[0].linear_1

    def prepare(self, state: Tensor, times: Tensor) -> Prepared:
        """Precompute the step-invariant parts of the first layer.

        state: [B, obs_dim]; times: [K] the sampler's network time inputs in order.
        """
        lin = self._first_linear()
        d = self.action_dim * self.horizon_steps
        w = lin.weight
        time_bias = self.time_embedding(times) @ w[:, d : d + self.time_dim].T
        state_bias = torch.addmm(lin.bias, self.encode_state(state), w[:, d + self.time_dim :].T)
        return Prepared(state_bias=state_bias, time_bias=time_bias, w_x=w[:, :d].T)

    def step(self, x_flat: Tensor, k: int, prep: Prepared) -> Tensor:
        """Network output ``[B, H*A]`` for sampler step ``k`` given ``x_flat [B, H*A]``.

        Same arithmetic as :meth:`forward`, called through ``torch.nn.functional`` to keep the
        per-step Python overhead low (it dominates at batch 1-4).
        """
        h = torch.addmm(prep.state_bias + prep.time_bias[k], x_flat, prep.w_x)
        if not self._residual:
            first = self.mlp_mean.moduleList[0]
            for name, m in first.named_children():
                if name != "linear_1":
                    h = m(h)
            for m in self.mlp_mean.moduleList[1:]:
                h = m(h)
            return h
        layers = self.mlp_mean.layers
        n = len(layers)
        for i in range(1, n - 2):
            blk = layers[i]
            if hasattr(blk, "norm1") or not isinstance(blk.act, nn.Mish):
                h = blk(h)
                continue
            r = F.linear(F.mish(h), blk.l1.weight, blk.l1.bias)
            h = h + F.linear(F.mish(r), blk.l2.weight, blk.l2.bias)
        out = F.linear(h, layers[n - 2].weight, layers[n - 2].bias)
        last = layers[n - 1]
        return out if isinstance(last, nn.Identity) else last(out)
