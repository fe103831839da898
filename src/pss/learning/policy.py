"""The steering policy: ``obs -> z [B, k or D] -> w [B, D] -> chunk [B, H, A]``.

Observations follow the actor's spec (``actor.encoder.spec``, pss.observation): a dict of
``[B, ...]`` arrays, or one ``[B, o]`` array for the flat state. One object composes the SAC actor, the latent map (paper Eq. latent: ``w = V_k z + V_perp eps``)
and the frozen generator, with its own seeded streams for the actor's sampling and for the
complement. Every place that acts with a trained actor uses it: the learner (training), the
evaluations, the robot session and deployment. :meth:`SteeringPolicy.fork` gives an independent
copy (new streams, the same actor and basis), so evaluating never disturbs the training streams.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from pss.learning.base_features import add_base_features
from pss.rl.encoders import to_tensors
from pss.steering.latent_map import LatentMap
from pss.utils.common import derive_seed


class SteeringPolicy:
    """An actor composed with a latent map and its generator.

    ``actor.sample(obs [B, o], deterministic, generator) -> (z [B, a], log pi [B])`` is the SAC
    actor's interface (:class:`pss.rl.networks.Actor`); ``actor_rng`` is the stream its samples
    come from, ``latent``'s own stream the complement's. ``actor`` may be replaced between calls
    (the robot session swaps in the learner's newest snapshot).
    """

    def __init__(
        self,
        actor: nn.Module,
        latent: LatentMap,
        actor_rng: torch.Generator,
        deterministic: bool = False,
    ) -> None:
        self.actor, self.latent, self.actor_rng = actor, latent, actor_rng
        self.deterministic = deterministic
        self.last: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None
        """``(obs [B, o], z [B, a], log pi [B])`` of the latest query (unit-box log-density;
        what :class:`pss.learning.diagnostics.ValueCheck` reads)."""

    @classmethod
    def seeded(
        cls, actor: nn.Module, latent: LatentMap, seed: int, deterministic: bool = False
    ) -> SteeringPolicy:
        """A policy whose two streams are derived from ``seed``: the actor's from
        ``(seed, "actor")``, the complement's from ``(seed, "complement")`` (a copy of
        ``latent``, so the caller's map keeps its own stream)."""
        return cls(actor, latent, torch.Generator(), deterministic).fork(seed)

    def fork(self, seed: int, deterministic: bool | None = None) -> SteeringPolicy:
        """An independent copy: the same actor, basis and bound, new streams from ``seed``."""
        latent = self.latent.fork(derive_seed(seed, "complement"))
        rng = torch.Generator(device=self.device).manual_seed(derive_seed(seed, "actor"))
        return SteeringPolicy(
            self.actor,
            latent,
            rng,
            self.deterministic if deterministic is None else deterministic,
        )

    @property
    def gen(self):
        """The frozen generator the noise is decoded by."""
        return self.latent.gen

    @property
    def device(self) -> torch.device:
        return next(self.actor.parameters()).device

    @property
    def action_dim(self) -> int:
        """k (PSS) or D (full latent)."""
        return self.latent.action_dim

    @torch.no_grad()
    def latent_action(self, obs: np.ndarray | torch.Tensor) -> torch.Tensor:
        """``z [B, k or D]`` sampled (or the mean, when deterministic) at normalized
        ``obs [B, o]``, inside ``[-bound, bound]``."""
        spec = self.actor.encoder.spec
        o = to_tensors(spec, add_base_features(spec, self.gen, obs), self.device)
        a, logp = self.actor.sample(o, self.deterministic, self.actor_rng)
        self.last = (o, a, logp)
        return a

    @torch.no_grad()
    def noise(self, obs: np.ndarray | torch.Tensor) -> torch.Tensor:
        """``w [B, D]`` at ``obs [B, o]``: the actor's ``z`` through the latent map (a fresh
        complement for PSS)."""
        return self.latent(self.latent_action(obs).to(self.latent.device), obs)

    @torch.no_grad()
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """``chunk [B, H, A]`` (normalized) at ``obs [B, o]``: what evaluation executes."""
        w = self.noise(obs)
        return self.gen.decode(obs, w).cpu().numpy()  # it checks and converts obs
