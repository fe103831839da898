"""The encoder a network puts in front of its observation, chosen per feature kind
(pss.observation): ``vector`` features are concatenated in spec order (no parameters, so a
state-only network is exactly the MLP it was before observation specs, weights and all).

An ``image`` feature is refused here in one line: PSS has no image encoder yet.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch import Tensor, nn

from pss.errors import PSSError
from pss.observation import ObservationSpec

ObsTensor = Tensor | Mapping[str, Tensor]
"""A batch of observations as tensors: ``{name: [..., *shape]}``, or one ``[..., n]`` tensor
for a one-feature spec."""


class ObservationEncoder(nn.Module):
    """``obs -> [..., out_dim]`` float features for an MLP head."""

    def __init__(self, spec: ObservationSpec) -> None:
        super().__init__()
        images = spec.image_features
        if images:
            raise PSSError(
                f"feature '{images[0]}' is an image: PSS has no image encoder yet (vector "
                "features only)"
            )
        self.spec = spec
        self.names = tuple(spec)
        self.out_dim = spec.vector_dim

    def forward(self, obs: ObsTensor) -> Tensor:
        if not isinstance(obs, Mapping):
            if len(self.names) != 1:
                raise PSSError(
                    f"this network takes the features {', '.join(self.names)}, got one tensor"
                )
            return obs
        if len(self.names) == 1:
            return obs[self.names[0]]
        return torch.cat([obs[n] for n in self.names], dim=-1)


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
