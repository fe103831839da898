"""Small torch helpers shared by the generators and the RL networks."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pss.errors import ConfigError

_ACTIVATIONS = {
    "ReLU": nn.ReLU,
    "ELU": nn.ELU,
    "GELU": nn.GELU,
    "Tanh": nn.Tanh,
    "Mish": nn.Mish,
    "Identity": nn.Identity,
    "Softplus": nn.Softplus,
}


def activation(name: str) -> nn.Module:
    """An activation module by DPPO's name (``Mish``, ``ReLU``, ``Tanh``, ...)."""
    try:
        return _ACTIVATIONS[name]()
    except KeyError:
        raise ConfigError(f"unknown activation '{name}'; known: {sorted(_ACTIVATIONS)}") from None


def random_shift(img: Tensor, pad: int, shifts: Tensor) -> Tensor:
    """DrQ-v2's random shift (``drqv2.py``, ``RandomShiftsAug``): ``img [N, H, W, C]`` padded
    by ``pad`` pixels (edges replicated) and cropped back at the integer offsets
    ``shifts [N, 2]`` in ``[0, 2 pad]`` (x, y); returns float ``[N, H, W, C]`` (0-255)."""
    n, h, w, _ = img.shape
    x = F.pad(img.permute(0, 3, 1, 2).float(), (pad, pad, pad, pad), mode="replicate")
    rows = torch.arange(h, device=img.device)[None, :] + shifts[:, 1:2]  # [N, H]
    cols = torch.arange(w, device=img.device)[None, :] + shifts[:, 0:1]  # [N, W]
    idx_r = rows[:, None, :, None].expand(n, x.shape[1], h, x.shape[3])
    x = torch.gather(x, 2, idx_r)
    idx_c = cols[:, None, None, :].expand(n, x.shape[1], h, w)
    x = torch.gather(x, 3, idx_c)
    return x.permute(0, 2, 3, 1)
