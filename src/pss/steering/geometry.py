"""How well one global steering basis fits each state (docs/adaptive.md).

PSS keeps the top-k eigenvectors ``V_k`` of the response Gram averaged over probe states,
``C = (1/N) sum_j R_j R_j^T`` (paper Eq. 4). Each state has its own Gram ``C_j = R_j R_j^T`` and
its own top-k subspace ``U_j``. This module measures, per state:

- ``energy_own``: the share of the state's response energy its own top-k captures,
  ``sum_{i <= k} lambda_i(C_j) / tr(C_j)`` (the best any k-dimensional basis can do there);
- ``energy_global``: the share the global basis captures there, ``tr(V_k^T C_j V_k) / tr(C_j)``;
- ``angles``: the k principal angles between ``span(U_j)`` and ``span(V_k)``, in degrees
  (``arccos`` of the singular values of ``U_j^T V_k``; 0 when they agree, 90 when orthogonal).

The gap ``energy_own - energy_global`` is what a state-adaptive basis could gain at that state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pss.errors import PSSError


@dataclass(frozen=True)
class StateGeometry:
    energy_own: np.ndarray
    """[N] share of each state's response energy in its own top-k subspace."""
    energy_global: np.ndarray
    """[N] share in the global basis' span."""
    angles: np.ndarray
    """[N, k] principal angles (degrees, ascending) between the two subspaces."""

    def summary(self) -> dict[str, float]:
        """Medians and quartiles over the states (the figures docs/adaptive.md tabulates)."""
        gap = self.energy_own - self.energy_global
        q = lambda x: [float(v) for v in np.percentile(x, [25, 50, 75])]  # noqa: E731
        return {
            "states": int(len(gap)),
            "k": int(self.angles.shape[1]),
            "energy_own_quartiles": q(self.energy_own),
            "energy_global_quartiles": q(self.energy_global),
            "gap_quartiles": q(gap),
            "largest_angle_deg_quartiles": q(self.angles[:, -1]),
            "mean_angle_deg_quartiles": q(self.angles.mean(1)),
        }


def per_state_geometry(responses: torch.Tensor | np.ndarray, Vk: np.ndarray) -> StateGeometry:
    """Per-state geometry of ``responses [N, D, M]`` (each state's ``R_j``: row i is the chunk's
    response to noise coordinate i, as ``pss.steering.probe.response_matrices`` returns) against
    the global basis ``Vk [D, k]`` (orthonormal columns)."""
    R = torch.as_tensor(responses, dtype=torch.float64)
    V = torch.as_tensor(np.asarray(Vk), dtype=torch.float64)
    if R.ndim != 3 or V.ndim != 2 or R.shape[1] != V.shape[0]:
        raise PSSError(
            f"per_state_geometry: responses must be [N, D, M] and the basis [D, k] with the same "
            f"D, got {list(R.shape)} and {list(V.shape)}"
        )
    k = V.shape[1]
    C = R @ R.transpose(1, 2)  # [N, D, D], the per-state Gram
    lam, U = torch.linalg.eigh(0.5 * (C + C.transpose(1, 2)))  # ascending
    lam = lam.clamp_min(0.0)
    total = lam.sum(1)
    if bool((total <= 0).any()):
        raise PSSError("per_state_geometry: a state's responses are all zero (no energy)")
    own = lam[:, -k:].sum(1) / total
    glob = torch.einsum("dk,nde,ek->n", V, C, V) / total
    Uk = U[:, :, -k:]  # [N, D, k], the state's own top-k
    cos = torch.linalg.svdvals(Uk.transpose(1, 2) @ V).clamp(0.0, 1.0)  # descending
    angles = torch.rad2deg(torch.arccos(cos))  # ascending
    return StateGeometry(own.numpy(), glob.numpy(), angles.numpy())
