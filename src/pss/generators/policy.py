"""Shared machinery of the MLP generators: device placement, input checks, prior sampling."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from pss.data.normalization import Normalization
from pss.generators.base import ArrayLike, batch_size, check_decode_inputs, spec_of
from pss.generators.config import GeneratorConfig
from pss.generators.mlp import DiffusionMLP
from pss.observation import ObservationSpec


def build_network(cfg: GeneratorConfig) -> DiffusionMLP:
    """A freshly initialised backbone of the shape ``cfg.backbone`` describes."""
    b = cfg.backbone
    return DiffusionMLP(
        action_dim=b.action_dim,
        horizon_steps=b.horizon,
        cond_dim=b.obs_dim,
        time_dim=b.time_dim,
        mlp_dims=list(b.mlp_dims),
        cond_mlp_dims=list(b.cond_mlp_dims) or None,
        activation_type=b.activation,
        use_layernorm=b.use_layernorm,
        residual_style=b.residual,
    )


class MLPGenerator:
    """A frozen ``DiffusionMLP`` plus a deterministic sampler (subclasses define which).

    Attributes:
        network: the backbone (kept in eval mode, gradients off during decode).
        config: the resolved :class:`GeneratorConfig`.
        normalization: dataset statistics the chunk is normalized with (may be ``None``).
        metadata: free-form training metadata (task, epochs, data hash, ...).
    """

    family: str = ""

    def __init__(
        self,
        network: DiffusionMLP,
        config: GeneratorConfig,
        normalization: Normalization | None = None,
        metadata: dict[str, Any] | None = None,
        device: str | torch.device = "cpu",
    ) -> None:
        self.config = config
        self.normalization = normalization
        self.metadata = dict(metadata or {})
        self.device = torch.device(device)
        self.network = network.to(self.device).eval()
        b = config.backbone
        self.obs_dim = b.obs_dim
        self.horizon = b.horizon
        self.action_dim = b.action_dim
        self.noise_dim = b.noise_dim
        self.cuda_graphs = False
        """Capture the whole K-step decode as one CUDA graph per batch size (GPU only)."""
        self._graphs: dict[int, tuple] = {}
        self._setup()

    # subclasses ---------------------------------------------------------------------------
    def _setup(self) -> None:
        """Precompute sampler constants on ``self.device``."""

    def _decode(self, obs: Tensor, noise: Tensor) -> Tensor:
        """``obs [B, obs_dim], noise [B, D] -> [B, H, A]``; inputs already validated."""
        raise NotImplementedError

    def loss(
        self, actions: Tensor, obs: Tensor, generator: torch.Generator | None = None
    ) -> Tensor:
        """Training loss of the backbone on ``actions [B, H, A]`` given ``obs [B, obs_dim]``."""
        raise NotImplementedError

    # contract -----------------------------------------------------------------------------
    @property
    def noise_shape(self) -> tuple[int, ...]:
        """``(H, A)``: DPPO's MLPs denoise the whole chunk, so the noise has its shape."""
        return (self.horizon, self.action_dim)

    @property
    def nfe(self) -> int:
        return self.config.nfe

    @property
    def observation_spec(self) -> ObservationSpec:
        """The spec recorded in the checkpoint's metadata, else the flat state of ``obs_dim``."""
        return spec_of(self.metadata, self.obs_dim)

    def decode(self, obs: ArrayLike, noise: ArrayLike) -> Tensor:
        """``obs [B, obs_dim], noise [B, D] -> chunk [B, H, A]`` in [-clip, clip], no autograd."""
        o, w = check_decode_inputs(self, obs, noise)
        with torch.no_grad():
            if self.cuda_graphs and self.device.type == "cuda":
                return self._graph_decode(o, w)
            return self._decode(o, w)

    def _graph_decode(self, o: Tensor, w: Tensor) -> Tensor:
        """The decode replayed from a CUDA graph captured for this batch size (one launch for
        all K steps instead of a few dozen kernels per step). Same arithmetic as ``_decode``."""
        b = o.shape[0]
        if b not in self._graphs:
            so, sw = o.clone(), w.clone()
            side = torch.cuda.Stream()
            side.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(side):  # warm-up outside the capture (allocator, kernels)
                for _ in range(2):
                    self._decode(so, sw)
            torch.cuda.current_stream().wait_stream(side)
            graph = torch.cuda.CUDAGraph()
            with torch.cuda.graph(graph):
                out = self._decode(so, sw)
            self._graphs[b] = (graph, so, sw, out)
        graph, so, sw, out = self._graphs[b]
        so.copy_(o)
        sw.copy_(w)
        graph.replay()
        return out.clone()

    def sample(
        self, obs: ArrayLike, generator: torch.Generator | None = None, return_noise: bool = False
    ) -> Tensor | tuple[Tensor, Tensor]:
        """Decode prior noise ``w ~ N(0, I_D)``; with ``return_noise`` also return ``w [B, D]``."""
        n = batch_size(obs)
        w = torch.randn(max(n, 0), self.noise_dim, generator=generator, device=self.device)
        chunk = self.decode(obs, w)
        return (chunk, w) if return_noise else chunk

    def close(self) -> None:
        """Nothing to release: a local base holds no connection (the protocol's ``close``)."""

    def to(self, device: str | torch.device) -> MLPGenerator:
        self.device = torch.device(device)
        self.network.to(self.device)
        self._graphs.clear()
        self._setup()
        return self

    def describe(self) -> dict[str, Any]:
        """What ``pss info`` prints: family, dims, NFE, sampler and training metadata."""
        return {
            "family": self.family,
            "obs_dim": self.obs_dim,
            "noise_dim": self.noise_dim,
            "horizon": self.horizon,
            "action_dim": self.action_dim,
            "nfe": self.nfe,
            "parameters": sum(p.numel() for p in self.network.parameters()),
            "config": self.config.to_dict(),
            "has_normalization": self.normalization is not None,
            "metadata": self.metadata,
        }
