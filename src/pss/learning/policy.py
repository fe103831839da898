"""A trained actor as a chunk policy: ``obs [B, o] -> chunk [B, H, A]`` through the latent map and
the frozen generator (what evaluation and deployment run)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from pss.steering.latent_env import LatentMap
from pss.utils.common import derive_seed


class ActorPolicy:
    """The SAC actor composed with a latent map and the generator.

    It has its own seeded streams for the actor's sampling and the complement, so evaluating
    never disturbs the training streams.
    """

    def __init__(
        self,
        actor: nn.Module,
        latent: LatentMap,
        seed: int,
        deterministic: bool = False,
    ) -> None:
        self.actor, self.gen, self.deterministic = actor, latent.gen, deterministic
        # a copy of the map with its own complement stream
        self.latent = LatentMap(
            latent.gen, latent.basis, latent.bound, derive_seed(seed, "complement")
        )
        self.device = next(actor.parameters()).device
        self.g = torch.Generator(device=self.device).manual_seed(derive_seed(seed, "actor"))
        self.last: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None
        """``(obs [B, o], z [B, a], log pi [B])`` of the latest query (unit-box log-density;
        what :class:`pss.learning.diagnostics.ValueCheck` reads)."""

    @torch.no_grad()
    def latent_action(self, obs: np.ndarray) -> torch.Tensor:
        """``z [B, k or D]`` sampled (or the mean, when deterministic) at ``obs [B, o]``."""
        o = torch.as_tensor(np.asarray(obs), dtype=torch.float32, device=self.device)
        a, logp = self.actor.sample(o, self.deterministic, self.g)
        self.last = (o, a, logp)
        return a

    @torch.no_grad()
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        w = self.latent(self.latent_action(obs))
        o = torch.as_tensor(np.asarray(obs), dtype=torch.float32, device=self.gen.device)
        return self.gen.decode(o, w).cpu().numpy()
