"""The backbone of a visual base: an image encoder and a few state entries condition DPPO's
``DiffusionMLP`` (docs/visual.md).

The encoder follows the recipe robot-learning codebases use for small visual policies:

* 3x3 convolutions with GroupNorm and Mish (Diffusion Policy swaps BatchNorm for GroupNorm so
  that the EMA of the weights stays consistent with its normalization statistics);
* a spatial softmax (Levine et al. 2016; robomimic ``SpatialSoftmax``): a 1x1 convolution to
  K keypoint maps, a softmax over the pixels of each, and its expected (x, y) in [-1, 1];
* a linear projection of the 2K coordinates to ``features`` numbers.

The condition is ``cat[image features, state[:, state_indices]]``; the decoder is the state
base's ``DiffusionMLP`` with that condition in place of the state, so the DDIM and Euler
samplers (and their one-encoding-per-decode fast path) are unchanged: the image is encoded
once per decode, not once per denoising step.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor, nn

from pss.errors import ConfigError
from pss.generators.config import VisionConfig
from pss.generators.mlp import DiffusionMLP, Prepared
from pss.utils.nn import random_shift


class SpatialSoftmax(nn.Module):
    """``[N, C, H, W] -> [N, 2K]``: the expected (x, y) of each of K keypoint maps, in [-1, 1]."""

    def __init__(self, channels: int, height: int, width: int, keypoints: int) -> None:
        super().__init__()
        self.keypoints = nn.Conv2d(channels, keypoints, 1)
        ys, xs = torch.meshgrid(
            torch.linspace(-1.0, 1.0, height), torch.linspace(-1.0, 1.0, width), indexing="ij"
        )
        self.register_buffer("grid", torch.stack([xs.reshape(-1), ys.reshape(-1)], 1), False)

    def forward(self, x: Tensor) -> Tensor:
        maps = self.keypoints(x).flatten(2)  # [N, K, H*W]
        attention = torch.softmax(maps, dim=-1)
        return (attention @ self.grid).flatten(1)  # [N, K, 2] -> [N, 2K]


class ImageEncoder(nn.Module):
    """``uint8 (or float 0-255) [N, S, S, 3] -> [N, features]``."""

    def __init__(self, cfg: VisionConfig) -> None:
        super().__init__()
        if len(cfg.channels) != len(cfg.strides) or not cfg.channels:
            raise ConfigError(
                f"field 'vision.strides' needs one stride per entry of 'vision.channels', got "
                f"{list(cfg.strides)} for {list(cfg.channels)}"
            )
        layers: list[nn.Module] = []
        c, side = 3, cfg.image_size
        for out, stride in zip(cfg.channels, cfg.strides, strict=True):
            if out % cfg.groups:
                raise ConfigError(
                    f"field 'vision.channels' must be multiples of vision.groups={cfg.groups}, "
                    f"got {list(cfg.channels)}"
                )
            layers += [
                nn.Conv2d(c, out, 3, stride=stride, padding=1),
                nn.GroupNorm(cfg.groups, out),
                nn.Mish(),
            ]
            c, side = out, (side - 1) // stride + 1
        self.convs = nn.Sequential(*layers)
        self.pool = SpatialSoftmax(c, side, side, cfg.keypoints)
        self.project = nn.Linear(2 * cfg.keypoints, cfg.features)
        self.image_size = cfg.image_size

    def forward(self, img: Tensor) -> Tensor:
        x = img.permute(0, 3, 1, 2).float() / 127.5 - 1.0
        return self.project(self.pool(self.convs(x)))


class VisualBackbone(nn.Module):
    """``(x [B, H, A], t [B], obs {"state": [B, obs_dim], "image.<camera>": [B, S, S, 3]})
    -> [B, H, A]``.

    ``obs`` is what :class:`pss.generators.policy.MLPGenerator` hands its network, named as the
    observation's features: the whole state vector (the base reads ``state_indices`` of it)
    and the frame."""

    def __init__(self, core: DiffusionMLP, vision: VisionConfig) -> None:
        super().__init__()
        if core.cond_dim != vision.cond_dim:
            raise ConfigError(
                f"the decoder's condition width {core.cond_dim} is not the vision's "
                f"{vision.cond_dim} (features + state entries)"
            )
        self.encoder = ImageEncoder(vision)
        self.feature = vision.feature
        self.core = core
        self.register_buffer(
            "state_indices", torch.tensor(vision.state_indices, dtype=torch.long), False
        )
        self.action_dim, self.horizon_steps = core.action_dim, core.horizon_steps

    def condition(self, obs: Mapping[str, Tensor]) -> Tensor:
        """``[B, features + len(state_indices)]``: the decoder's condition."""
        feats = self.encoder(obs[self.feature])
        if self.state_indices.numel() == 0:
            return feats
        return torch.cat([feats, obs["state"].index_select(1, self.state_indices)], dim=1)

    def forward(self, x: Tensor, time: Tensor, obs: Mapping[str, Tensor]) -> Tensor:
        return self.core(x, time, self.condition(obs))

    def prepare(self, obs: Mapping[str, Tensor], times: Tensor) -> Prepared:
        """:meth:`DiffusionMLP.prepare` on the condition (the image encoded once per decode)."""
        return self.core.prepare(self.condition(obs), times)

    def step(self, x_flat: Tensor, k: int, prep: Prepared) -> Tensor:
        return self.core.step(x_flat, k, prep)


def shift_images(img: Tensor, pad: int, generator: torch.Generator | None = None) -> Tensor:
    """Random-shift augmentation of a training batch (DrQ's, as Diffusion Policy's random crop):
    ``img [N, S, S, 3]`` padded by ``pad`` replicated pixels and cropped back at a random
    integer offset per frame drawn from ``generator``; float 0-255 out."""
    if pad <= 0:
        return img.float()
    shifts = torch.randint(
        0, 2 * pad + 1, (img.shape[0], 2), generator=generator, device=img.device
    )
    return random_shift(img, pad, shifts)


__all__ = ["ImageEncoder", "SpatialSoftmax", "VisualBackbone", "shift_images"]
