"""The latent map (paper Eq. latent): ``action [B, k or D] -> noise w [B, D]``, the one place the
latent bound is applied. The gym wrappers around it are in :mod:`pss.steering.latent_env`."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from pss.errors import PSSError
from pss.generators.base import Generator
from pss.steering.basis import SteeringBasis

if TYPE_CHECKING:
    from pss.steering.adaptive import StateBasis


class LatentMap:
    """``action [B, k or D] -> noise w [B, D]``: the one place the latent bound is applied.

    PSS (paper Eq. latent): ``w = V_k z + V_perp eps`` with ``eps ~ N(0, I_{D-k})`` drawn anew
    at every call from the map's seeded stream, so for ``z ~ N(0, I_k)`` the noise ``w`` is
    exactly the prior ``N(0, I_D)``. Full latent (no basis): ``w`` is the action itself.
    Actions are clipped to ``[-bound, bound]`` first (SAC's actor already stays inside; the
    warm-up's prior draws and any caller's actions may not).
    """

    def __init__(
        self,
        gen: Generator,
        basis: SteeringBasis | None,
        bound: float,
        seed: int = 0,
        state_basis: StateBasis | None = None,
    ) -> None:
        if not bound > 0:
            raise PSSError(f"field 'bound' must be a positive number, got {bound!r}")
        self.gen, self.basis, self.bound = gen, basis, float(bound)
        self.device = gen.device
        d = gen.noise_dim
        if basis is not None and basis.dim != d:
            raise PSSError(f"basis has D={basis.dim} but the generator's noise dimension is {d}")
        if state_basis is not None and (basis is None or state_basis.k != basis.k):
            raise PSSError(
                "a state-adaptive basis needs the run's global basis with the same k (PSS, "
                "not full latent)"
            )
        self.action_dim = basis.k if basis is not None else d
        self.rng = torch.Generator(device=gen.device).manual_seed(seed)
        self.state_basis = state_basis
        """Controlled directions chosen per decode from the observation (docs/adaptive.md);
        ``None``: the global basis."""
        if basis is not None:
            self._vk, self._vp = basis.torch_parts(gen.device)

    @property
    def follows_state(self) -> bool:
        """Whether the map needs each decode's observation (a state-adaptive basis)."""
        return self.state_basis is not None

    def set_basis(self, basis: SteeringBasis) -> None:
        """Steer along ``basis`` from the next call on (a re-probe; same D and k)."""
        if self.basis is None or basis.dim != self.basis.dim or basis.k != self.basis.k:
            raise PSSError("set_basis: the new basis must have the map's D and k")
        self.basis = basis
        self._vk, self._vp = basis.torch_parts(self.device)

    def reseed(self, seed: int) -> None:
        self.rng.manual_seed(seed)

    def fork(self, seed: int) -> LatentMap:
        """The same map (generator, basis, bound) with its own complement stream from ``seed``."""
        return LatentMap(self.gen, self.basis, self.bound, seed, self.state_basis)

    def clip(self, action: np.ndarray) -> np.ndarray:
        """``action`` clipped to the latent box, as float32 (what the replay stores)."""
        return np.clip(np.asarray(action, np.float32), -self.bound, self.bound)

    def __call__(self, action: torch.Tensor | np.ndarray, obs: Any = None) -> torch.Tensor:
        """``w [B, D]`` for ``action [B, k or D]``; ``obs`` (the batch's observations, what
        the base decodes from) is read only by a state-adaptive basis, which needs it."""
        a = torch.as_tensor(action, dtype=torch.float32, device=self.device)
        a = a.clamp(-self.bound, self.bound)
        if self.basis is None:
            return a
        if self.state_basis is not None:
            if obs is None:
                raise PSSError(
                    "this run's steering basis follows the state (field 'adapt'): the latent "
                    "map needs each decode's observation"
                )
            Vk = self.state_basis.controlled(obs).to(self.device)  # [B, D, k]
            eps = torch.randn(a.shape[0], Vk.shape[1], generator=self.rng, device=self.device)
            # w = V_k(s) z + (I - V_k(s) V_k(s)^T) eps: the complement in the state's own
            # orthogonal complement (pss.steering.adaptive)
            inside = torch.einsum("bdk,bd->bk", Vk, eps)
            return torch.einsum("bdk,bk->bd", Vk, a - inside) + eps
        eps = torch.randn(
            a.shape[0], self._vp.shape[0], generator=self.rng, device=self.device
        )  # fresh every decode
        return a @ self._vk + eps @ self._vp
