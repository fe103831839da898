"""The decoder-response probe (paper Sec. III-B, Eqs. fd, response, energy).

For N probe states ``s_j`` with one base noise ``w_j ~ N(0, I_D)`` each, forward differences along
every coordinate give the rows of the local response ``R_j [D, M]`` (M = H * A)::

    R_j[i, :] = (f(s_j, w_j + delta e_i) - f(s_j, w_j)) / delta                     (Eq. fd)

measured on the normalized, clamped chunk. The uncentred Gram matrix
``C = (1/N) sum_j R_j R_j^T`` is eigen-decomposed, eigenvalues sorted descending, and the
cumulative response energy ``E(k) = sum_{i<=k} lambda_i / sum_i lambda_i`` is compared with the
isotropic ``k / D``. All N (D + 1) decodes are batched (in chunks of ``max_batch`` rows).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from pss.errors import PSSError
from pss.generators.base import Generator


@dataclass(frozen=True)
class ResponseSpectrum:
    """``eigenvalues [D]`` (descending), ``eigenvectors [D, D]`` (columns), ``gram [D, D]``."""

    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    gram: np.ndarray
    n_states: int
    delta: float
    checkpoint_hash: str = ""
    seconds: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def dim(self) -> int:
        return int(self.eigenvalues.shape[0])

    @property
    def energy(self) -> np.ndarray:
        """``[D]``: ``E(1) ... E(D)``."""
        lam = np.clip(self.eigenvalues, 0.0, None)
        total = lam.sum()
        return np.cumsum(lam) / total if total > 0 else np.linspace(1 / self.dim, 1, self.dim)

    def energy_at(self, k: int) -> float:
        return float(self.energy[k - 1])

    def smallest_k_for(self, fraction: float) -> int:
        """Smallest k with ``E(k) >= fraction``."""
        return int(np.searchsorted(self.energy, fraction - 1e-12) + 1)

    def to_json(self) -> dict[str, Any]:
        return {
            "D": self.dim,
            "eigenvalues": self.eigenvalues.tolist(),
            "energy": self.energy.tolist(),
            "N": self.n_states,
            "delta": self.delta,
            "checkpoint_hash": self.checkpoint_hash,
            "seconds": self.seconds,
            **self.meta,
        }


def response_matrices(
    gen: Generator,
    states: np.ndarray | torch.Tensor | Mapping[str, np.ndarray],
    base_noise: np.ndarray | torch.Tensor,
    delta: float = 0.05,
    max_batch: int = 8192,
) -> torch.Tensor:
    """Finite-difference responses ``R [N, D, M]`` (float64), all N (D + 1) decodes batched.

    states: [N, obs_dim], or for a base that reads images ``{feature: [N, ...]}`` (its own
    features, frames among them); base_noise: [N, D].
    """
    if delta <= 0:
        raise PSSError(f"field 'delta' must be positive, got {delta}")
    w = torch.as_tensor(base_noise, dtype=torch.float32, device=gen.device)
    n, d = w.shape
    if isinstance(states, Mapping):
        # every feature repeated D + 1 times per state, as the rows of the decodes
        feats = {k: np.asarray(v) for k, v in states.items()}
        rows = {len(v) for v in feats.values()}
        if rows != {n}:
            raise PSSError(f"probe: {sorted(rows)} states but {n} base noises")
        flat_s: Any = {k: np.repeat(v, d + 1, axis=0) for k, v in feats.items()}
    else:
        s = torch.as_tensor(states, dtype=torch.float32, device=gen.device)
        if s.shape[0] != n:
            raise PSSError(f"probe: {s.shape[0]} states but {n} base noises")
        flat_s = s[:, None, :].expand(n, d + 1, s.shape[1]).reshape(n * (d + 1), -1)
    # Row block j: [w_j, w_j + delta e_1, ..., w_j + delta e_D]  -> [N, D + 1, D]
    eye = torch.eye(d, device=gen.device) * delta
    perturbed = torch.cat([w[:, None, :], w[:, None, :] + eye[None]], dim=1)
    flat_w = perturbed.reshape(n * (d + 1), d)

    def rows_of(i: int) -> Any:
        part = slice(i, i + max_batch)
        return {k: v[part] for k, v in flat_s.items()} if isinstance(flat_s, dict) else flat_s[part]

    outs = [
        gen.decode(rows_of(i), flat_w[i : i + max_batch]).reshape(-1, gen.horizon * gen.action_dim)
        for i in range(0, flat_w.shape[0], max_batch)
    ]
    chunks = torch.cat(outs).double().reshape(n, d + 1, -1)
    return (chunks[:, 1:, :] - chunks[:, :1, :]) / delta


def response_spectrum(
    gen: Generator,
    states: np.ndarray | torch.Tensor | Mapping[str, np.ndarray],
    base_noise: np.ndarray | torch.Tensor,
    delta: float = 0.05,
    max_batch: int = 8192,
    checkpoint_hash: str = "",
) -> ResponseSpectrum:
    """Gram matrix ``C = (1/N) sum_j R_j R_j^T`` and its descending eigen-decomposition."""
    t0 = time.time()
    R = response_matrices(gen, states, base_noise, delta, max_batch)
    C = torch.einsum("nim,njm->ij", R, R) / R.shape[0]
    C = 0.5 * (C + C.T)
    lam, V = torch.linalg.eigh(C.cpu())
    order = torch.argsort(lam, descending=True)
    lam, V = lam[order].numpy(), V[:, order].numpy()
    # Fix each eigenvector's sign (largest-magnitude entry positive) so bases are reproducible.
    signs = np.sign(V[np.abs(V).argmax(axis=0), np.arange(V.shape[1])])
    V = V * np.where(signs == 0, 1.0, signs)
    return ResponseSpectrum(
        lam, V, C.cpu().numpy(), int(R.shape[0]), float(delta), checkpoint_hash, time.time() - t0
    )
