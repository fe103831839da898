"""The latent map (paper Eq. latent): ``action [B, k or D] -> noise w [B, D]``, the one place the
latent bound is applied. The gym wrappers around it are in :mod:`pss.steering.latent_env`."""

from __future__ import annotations

import numpy as np
import torch

from pss.errors import PSSError
from pss.generators.base import Generator
from pss.steering.basis import SteeringBasis


class LatentMap:
    """``action [B, k or D] -> noise w [B, D]``: the one place the latent bound is applied.

    PSS (paper Eq. latent): ``w = V_k z + V_perp eps`` with ``eps ~ N(0, I_{D-k})`` drawn anew
    at every call from the map's seeded stream, so for ``z ~ N(0, I_k)`` the noise ``w`` is
    exactly the prior ``N(0, I_D)``. Full latent (no basis): ``w`` is the action itself.
    Actions are clipped to ``[-bound, bound]`` first (SAC's actor already stays inside; the
    warm-up's prior draws and any caller's actions may not).
    """

    def __init__(
        self, gen: Generator, basis: SteeringBasis | None, bound: float, seed: int = 0
    ) -> None:
        if not bound > 0:
            raise PSSError(f"field 'bound' must be a positive number, got {bound!r}")
        self.gen, self.basis, self.bound = gen, basis, float(bound)
        self.device = gen.device
        d = gen.noise_dim
        if basis is not None and basis.dim != d:
            raise PSSError(f"basis has D={basis.dim} but the generator's noise dimension is {d}")
        self.action_dim = basis.k if basis is not None else d
        self.rng = torch.Generator(device=gen.device).manual_seed(seed)
        if basis is not None:
            self._vk, self._vp = basis.torch_parts(gen.device)

    def reseed(self, seed: int) -> None:
        self.rng.manual_seed(seed)

    def fork(self, seed: int) -> LatentMap:
        """The same map (generator, basis, bound) with its own complement stream from ``seed``."""
        return LatentMap(self.gen, self.basis, self.bound, seed)

    def clip(self, action: np.ndarray) -> np.ndarray:
        """``action`` clipped to the latent box, as float32 (what the replay stores)."""
        return np.clip(np.asarray(action, np.float32), -self.bound, self.bound)

    def __call__(self, action: torch.Tensor | np.ndarray) -> torch.Tensor:
        a = torch.as_tensor(action, dtype=torch.float32, device=self.device)
        a = a.clamp(-self.bound, self.bound)
        if self.basis is None:
            return a
        eps = torch.randn(
            a.shape[0], self._vp.shape[0], generator=self.rng, device=self.device
        )  # fresh every decode
        return a @ self._vk + eps @ self._vp
