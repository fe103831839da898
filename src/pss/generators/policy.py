"""Shared machinery of the MLP generators: device placement, input checks, prior sampling."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor

from pss.data.normalization import Normalization
from pss.generators.base import (
    ArrayLike,
    GeneratorInputError,
    as_batch,
    batch_size,
    check_decode_inputs,
    checked_features,
    spec_of,
)
from pss.generators.config import GeneratorConfig
from pss.generators.mlp import DiffusionMLP
from pss.generators.vision import VisualBackbone
from pss.observation import ObservationSpec


def build_network(cfg: GeneratorConfig) -> DiffusionMLP | VisualBackbone:
    """A freshly initialised backbone of the shape ``cfg.backbone`` describes (behind the
    image encoder of ``cfg.vision`` for a visual base)."""
    b = cfg.backbone
    core = DiffusionMLP(
        action_dim=b.action_dim,
        horizon_steps=b.horizon,
        cond_dim=b.obs_dim if cfg.vision is None else cfg.vision.cond_dim,
        time_dim=b.time_dim,
        mlp_dims=list(b.mlp_dims),
        cond_mlp_dims=list(b.cond_mlp_dims) or None,
        activation_type=b.activation,
        use_layernorm=b.use_layernorm,
        residual_style=b.residual,
    )
    return core if cfg.vision is None else VisualBackbone(core, cfg.vision)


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
        network: DiffusionMLP | VisualBackbone,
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
        if config.vision is not None:
            spec = self.observation_spec  # a recorded spec must hold the frame the base reads
            frame = spec.get(config.vision.feature)
            size = config.vision.image_size
            if frame is None or frame.shape != (size, size, 3):
                raise GeneratorInputError(
                    f"the base reads {config.vision.feature} uint8[{size}, {size}, 3], but its "
                    f"observation_spec is ({spec.describe()})"
                )

    # subclasses ---------------------------------------------------------------------------
    def _setup(self) -> None:
        """Precompute sampler constants on ``self.device``."""

    def _decode(self, obs: Tensor | dict[str, Tensor], noise: Tensor) -> Tensor:
        """``obs [B, obs_dim]`` (a visual base: ``{"state", "image.<camera>"}``), ``noise [B, D]`` ->
        ``[B, H, A]``; inputs already validated."""
        raise NotImplementedError

    def loss(
        self,
        actions: Tensor,
        obs: Tensor | dict[str, Tensor],
        generator: torch.Generator | None = None,
    ) -> Tensor:
        """Training loss of the backbone on ``actions [B, H, A]`` given ``obs [B, obs_dim]``
        (a visual base: ``{"state": [B, obs_dim], "image.<camera>": [B, S, S, 3]}``)."""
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
        """The spec recorded in the checkpoint's metadata, else the flat state of ``obs_dim``
        (and, for a visual base, its camera's frame after it)."""
        v = self.config.vision
        if v is not None and "observation_spec" not in self.metadata:
            return ObservationSpec.state(self.obs_dim).with_camera(v.camera, v.image_size)
        return spec_of(self.metadata, self.obs_dim)

    @property
    def reads_images(self) -> bool:
        """Whether the base conditions on a camera frame (a visual base)."""
        return self.config.vision is not None

    @torch.no_grad()
    def image_features(self, frames: ArrayLike) -> Tensor:
        """``[B, vision.features]``: the frozen image encoder's features of ``frames`` uint8
        ``[B, S, S, 3]`` (a visual base; what SAC observes in place of the frame when it
        borrows the base's encoder, docs/visual.md)."""
        v = self.config.vision
        if v is None:
            raise GeneratorInputError("this base reads no camera: it has no image features")
        img = torch.as_tensor(np.asarray(frames) if not isinstance(frames, Tensor) else frames)
        if img.dtype != torch.uint8 or tuple(img.shape[1:]) != (v.image_size, v.image_size, 3):
            raise GeneratorInputError(
                f"argument 'frames' must be uint8 of shape [B, {v.image_size}, {v.image_size}, 3], "
                f"got {img.dtype} {list(img.shape)}"
            )
        return self.network.encoder(img.to(self.device))

    def _inputs(self, obs: ArrayLike | dict, noise: ArrayLike) -> tuple:
        """Checked decode inputs on the device: ``(obs, noise [B, D])`` where ``obs`` is the
        vector part ``[B, obs_dim]``, or for a visual base ``{"state", "image.<camera>"}``."""
        v = self.config.vision
        if v is None:
            return check_decode_inputs(self, obs, noise)
        spec = self.observation_spec
        if not isinstance(obs, Mapping):
            raise GeneratorInputError(
                f"argument 'obs' must be a dict of the features {', '.join(spec)}: this base "
                f"reads the camera frame {v.feature} beside the state"
            )
        checked = checked_features(spec, obs)
        state = as_batch(spec.vector_part(checked), "obs", self.obs_dim, device=self.device)
        w = as_batch(noise, "noise", self.noise_dim, device=self.device, batch=state.shape[0])
        image = torch.from_numpy(np.array(checked[v.feature])).to(
            self.device
        )  # a copy: never read-only
        return {"state": state, v.feature: image}, w

    def decode(self, obs: ArrayLike | dict, noise: ArrayLike) -> Tensor:
        """``obs [B, obs_dim]`` (or a dict following :attr:`observation_spec`; a visual base
        needs one), ``noise [B, D]`` -> chunk ``[B, H, A]`` in [-clip, clip], no autograd."""
        o, w = self._inputs(obs, noise)
        with torch.no_grad():
            if self.cuda_graphs and self.device.type == "cuda" and not self.reads_images:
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
            "observation_spec": self.observation_spec.describe(),
            "metadata": self.metadata,
        }
