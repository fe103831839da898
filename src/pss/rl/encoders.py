"""The encoder a network puts in front of its observation, chosen per feature kind
(pss.observation):

- ``vector`` features are concatenated in spec order, with no parameters, so a state-only
  network is exactly the MLP it was before observation specs, weights and all;
- each ``image`` feature (uint8 ``[H, W, C]``) goes through a small convolutional encoder and a
  projection ``Linear -> LayerNorm -> Tanh`` to ``features`` numbers, the pixel encoder of
  SAC-AE / DrQ (Yarats et al. 2021; Kostrikov et al. 2020), placed before the vector features.

In SAC the critic owns the image encoder and trains it with its loss; the actor holds the same
modules but reads their output detached (DrQ-v2, ``drqv2.py``: ``obs.detach()`` for the actor),
so that its loss never moves them (pss.rl.sac).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import Tensor, nn

from pss.errors import PSSError
from pss.observation import ObservationSpec
from pss.utils.fields import ranged
from pss.utils.nn import random_shift  # noqa: F401 - where the SAC update takes it from

ObsTensor = Tensor | Mapping[str, Tensor]
"""A batch of observations as tensors: ``{name: [..., *shape]}``, or one ``[..., n]`` tensor
for a one-feature spec."""


@dataclass(frozen=True)
class ImageEncoderConfig:
    """The convolutional encoder of each image feature (used only where a spec has images).

    The default, three 3x3 convolutions of stride 2 and 32 channels, is the cheapest of those
    measured on this CPU at 64x64 that keeps DrQ's layout (docs/visual.md); DrQ-v2's own is
    ``strides (2, 1, 1, 1)``, four times slower here."""

    channels: ranged(int, ge=1) = 32
    """Channels of every convolution."""
    strides: tuple[ranged(int, ge=1), ...] = (2, 2, 2)
    """One 3x3 convolution (ReLU after each) per stride."""
    features: ranged(int, ge=1) = 50
    """Width of the projection after the convolutions (DrQ's 50)."""
    shift_pad: ranged(int, ge=0) = 4
    """Random-shift augmentation in the critic's update: pad by this many pixels (edge
    replicated) and crop back at a random offset, per sample (DrQ-v2; 0 turns it off)."""

    def to_dict(self) -> dict:
        return asdict(self)


class ConvEncoder(nn.Module):
    """``uint8 or float [..., H, W, C] (0-255) -> [..., features]`` in (-1, 1)."""

    def __init__(self, shape: tuple[int, ...], cfg: ImageEncoderConfig) -> None:
        super().__init__()
        h, w, c = shape
        layers: list[nn.Module] = []
        for s in cfg.strides:
            layers += [nn.Conv2d(c, cfg.channels, 3, stride=s), nn.ReLU()]
            c = cfg.channels
            h, w = (h - 3) // s + 1, (w - 3) // s + 1
            if h < 1 or w < 1:
                raise PSSError(
                    f"field 'sac.image.strides' {list(cfg.strides)} shrink a {shape[0]}x"
                    f"{shape[1]} image below one pixel; use fewer or smaller strides"
                )
        self.convs = nn.Sequential(*layers)
        self.project = nn.Sequential(
            nn.Linear(c * h * w, cfg.features), nn.LayerNorm(cfg.features), nn.Tanh()
        )
        self.out_dim = cfg.features

    def forward(self, img: Tensor) -> Tensor:
        lead = img.shape[:-3]
        x = img.reshape(-1, *img.shape[-3:]).permute(0, 3, 1, 2).float() / 255.0 - 0.5
        x = self.convs(x).flatten(1)
        return self.project(x).reshape(*lead, -1)


class ObservationEncoder(nn.Module):
    """``obs -> [..., out_dim]`` float features for an MLP head: the image features' encodings
    (spec order) then the vector features (spec order)."""

    def __init__(
        self,
        spec: ObservationSpec,
        image: ImageEncoderConfig | None = None,
        detach_images: bool = False,
    ) -> None:
        super().__init__()
        self.spec = spec
        self.names = tuple(n for n, f in spec.items() if f.kind == "vector")
        self.images = nn.ModuleDict(
            {
                _key(n): ConvEncoder(spec[n].shape, image or ImageEncoderConfig())
                for n in spec.image_features
            }
        )
        self.image_names = spec.image_features
        self.detach_images = detach_images
        self.out_dim = spec.vector_dim + sum(e.out_dim for e in self.images.values())

    def share_images_of(self, other: ObservationEncoder) -> None:
        """Use ``other``'s image encoders (the same modules, so the same weights)."""
        self.images = other.images

    def forward(self, obs: ObsTensor) -> Tensor:
        if not isinstance(obs, Mapping):
            if len(self.names) != 1 or self.image_names:
                raise PSSError(
                    f"this network takes the features {', '.join(self.spec)}, got one tensor"
                )
            return obs
        parts = []
        for n in self.image_names:
            z = self.images[_key(n)](obs[n])
            parts.append(z.detach() if self.detach_images else z)
        parts += [obs[n] for n in self.names]
        if len(parts) == 1:
            return parts[0]
        return torch.cat(parts, dim=-1)


def _key(name: str) -> str:
    """A ModuleDict key for a feature name (``image.cam`` has a dot, which modules refuse)."""
    return name.replace(".", "__")


def to_tensors(
    spec: ObservationSpec, obs: np.ndarray | Tensor | Mapping, device: torch.device | str
) -> ObsTensor:
    """Observations (arrays or tensors, a dict or, for a one-feature spec, one array) on
    ``device`` at each feature's dtype (float32 for float features)."""
    if not isinstance(obs, Mapping):
        return torch.as_tensor(obs, dtype=torch.float32, device=device)
    out = {}
    for name, feat in spec.items():
        x = obs[name]
        dtype = torch.uint8 if feat.dtype == "uint8" else torch.float32
        out[name] = torch.as_tensor(x, dtype=dtype, device=device)
    return out


def map_obs(obs: ObsTensor, fn) -> ObsTensor:
    """``fn`` applied to every feature tensor (indexing, repeating, moving)."""
    if isinstance(obs, Mapping):
        return {n: fn(x) for n, x in obs.items()}
    return fn(obs)
