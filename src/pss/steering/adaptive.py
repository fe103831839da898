"""State-adaptive steering bases: the controlled directions follow the state (docs/adaptive.md).

PSS keeps one global basis ``V_k`` for the whole run (paper Eq. pss); the paper names
"state-adaptive response bases" as its next step. Two of the variants here choose the controlled
directions per decode from the observation, ``V_k(s) [D, k]``:

- :class:`ClusteredBasis` (``adapt = "cluster"``): a few bases, one per k-means cluster of probe
  states (on the vector features the base reads), each the top-k of its cluster's response Gram;
  the decode's cluster is the nearest centroid;
- :class:`LocalBasis` (``adapt = "local"``): the top-k of the state's own response Gram, measured
  at decode time (batched finite differences, or the exact Jacobian of a local torch base).

The third (``adapt = "reprobe"``) keeps one basis at a time and re-estimates it over recent
replay states (``pss.learning.reprobe``); it uses :func:`aligned` the same way.

Every adaptive basis is aligned to a reference by orthogonal Procrustes: ``U Q`` with the
rotation ``Q [k, k]`` that brings ``U`` closest to the reference ``V_ref`` in Frobenius norm.
``span(U Q) = span(U)``, so the energy captured is the state's own; the alignment only chooses
coordinates in it, so that the actor's ``z_i`` means nearly the same direction from state to
state (and an eigenvector's arbitrary sign or order never flips it).

The complement is resampled in the state's own orthogonal complement:
``w = V_k(s) z + (I - V_k(s) V_k(s)^T) eps`` with ``eps ~ N(0, I_D)``, which for ``z ~ N(0, I_k)``
is exactly the prior, as Eq. pss is for the global basis.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from pss.errors import PSSError
from pss.generators.base import (
    Generator,
    base_inputs,
    conditioning,
    observation_spec_of,
)
from pss.steering.probe import jacobian_responses, response_matrices

ADAPT_KINDS = ("global", "reprobe", "cluster", "local")
"""How the steering basis adapts (``TrainConfig.adapt``); ``global`` is the paper's PSS."""


def procrustes_rotation(U: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """``Q [..., k, k]``: the orthogonal matrix minimizing ``||U Q - ref||_F`` for orthonormal
    columns ``U [..., D, k]`` and ``ref [D, k]`` (or ``[..., D, k]``): ``Q = A B^T`` for the SVD
    ``U^T ref = A S B^T`` (Schoenemann 1966)."""
    A, _, Bh = torch.linalg.svd(U.transpose(-1, -2) @ ref)
    return A @ Bh


def aligned(U: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """``U Q`` (module docstring): the same span as ``U [..., D, k]``, coordinates closest to
    ``ref``'s."""
    return U @ procrustes_rotation(U, ref)


def top_subspaces(C: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(U [N, D, k], energy [N])`` for Grams ``C [N, D, D]``: each one's top-k eigenvectors
    (largest first) and the share of its trace they capture (``nan`` where the trace is 0)."""
    lam, V = torch.linalg.eigh(0.5 * (C + C.transpose(-1, -2)))  # ascending
    lam = lam.clamp_min(0.0)
    total = lam.sum(-1)
    energy = lam[..., -k:].sum(-1) / torch.where(total > 0, total, torch.nan)
    return V[..., -k:].flip(-1), energy


class StateBasis(Protocol):
    """Controlled directions chosen per decode from the observation."""

    k: int

    def controlled(self, obs: Any) -> torch.Tensor:
        """``V_k(s) [B, D, k]`` (float32, orthonormal columns) for a batch of ``B``
        observations (what the base decodes from: an array, or a dict of features)."""
        ...


def _vector(gen: Generator, obs: Any) -> np.ndarray:
    """The vector features the base reads, ``[B, o]`` (what clusters are fit on)."""
    return np.asarray(conditioning(observation_spec_of(gen), obs), np.float64)


class ClusteredBasis:
    """One basis per cluster of probe states (module docstring). ``centroids [C, o]`` in the
    base's normalized vector features, ``bases [C, D, k]`` aligned to the global ``V_k``."""

    def __init__(self, gen: Generator, centroids: np.ndarray, bases: np.ndarray, meta=None):
        centroids, bases = np.asarray(centroids, np.float64), np.asarray(bases, np.float64)
        if centroids.ndim != 2 or bases.ndim != 3 or len(centroids) != len(bases):
            raise PSSError(
                f"clustered basis: centroids [C, o] and bases [C, D, k] must name the same C, "
                f"got {list(centroids.shape)} and {list(bases.shape)}"
            )
        if bases.shape[1] != gen.noise_dim:
            raise PSSError(
                f"clustered basis is for noise dimension D={bases.shape[1]}, but the generator "
                f"has D={gen.noise_dim}"
            )
        gram = np.einsum("cdk,cdl->ckl", bases, bases)
        if np.abs(gram - np.eye(bases.shape[2])).max() > 1e-5:
            raise PSSError("clustered basis: a cluster's basis is not orthonormal")
        self.gen, self.k = gen, int(bases.shape[2])
        self.centroids, self.bases = centroids, bases
        self.meta: dict[str, Any] = dict(meta or {})
        self._bases = torch.as_tensor(bases, dtype=torch.float32, device=gen.device)

    @property
    def n_clusters(self) -> int:
        return int(len(self.centroids))

    def assign(self, obs: Any) -> np.ndarray:
        """``[B]`` the nearest centroid of each observation's vector features."""
        x = _vector(self.gen, obs)
        if x.ndim != 2 or x.shape[1] != self.centroids.shape[1]:
            raise PSSError(
                f"clustered basis: observations must have {self.centroids.shape[1]} vector "
                f"features [B, {self.centroids.shape[1]}], got {list(x.shape)}"
            )
        d = ((x[:, None, :] - self.centroids[None]) ** 2).sum(-1)
        return d.argmin(1)

    def controlled(self, obs: Any) -> torch.Tensor:
        return self._bases[torch.as_tensor(self.assign(obs), device=self._bases.device)]

    def save(self, path: str | Path, checkpoint_hash: str = "") -> None:
        from pss.utils.common import save_npz

        save_npz(
            path,
            centroids=self.centroids,
            bases=self.bases,
            counts=np.asarray(self.meta.get("counts", []), np.int64),
            energy=np.asarray(self.meta.get("energy", []), np.float64),
            checkpoint_hash=checkpoint_hash,
        )

    @classmethod
    def load(cls, gen: Generator, path: str | Path, expect_hash: str = "") -> ClusteredBasis:
        """Read a ``clusters.npz`` :meth:`save` wrote; one line for a damaged or foreign file."""
        from pss.utils.common import load_npz

        f = load_npz(path, "clustered basis", ("centroids", "bases", "checkpoint_hash"))
        h = str(f["checkpoint_hash"])
        if expect_hash and h and h != expect_hash:
            raise PSSError(
                f"clustered basis '{path}' was fit on checkpoint {h}, not on this one "
                f"({expect_hash}); delete it to fit it again"
            )
        meta = {k: f[k].tolist() for k in ("counts", "energy") if k in f}
        return cls(gen, f["centroids"], f["bases"], meta)


def kmeans(x: np.ndarray, n_clusters: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(centroids [C', o], labels [N])``: k-means++ and Lloyd's iterations (SciPy's
    ``kmeans2``), seeded; clusters left empty are dropped, so ``C' <= n_clusters``."""
    from scipy.cluster.vq import kmeans2  # type: ignore[import-untyped]

    if not 1 <= n_clusters <= len(x):
        raise PSSError(
            f"field 'adapt_clusters' must be in [1, {len(x)}] (the states fit on), got {n_clusters}"
        )
    centroids, labels = kmeans2(
        x, n_clusters, iter=50, minit="++", seed=np.random.default_rng(seed)
    )
    used = np.unique(labels)
    remap = -np.ones(n_clusters, np.int64)
    remap[used] = np.arange(len(used))
    return centroids[used], remap[labels]


def fit_clusters(
    gen: Generator,
    states: Any,
    responses: torch.Tensor,
    Vk: np.ndarray,
    n_clusters: int,
    seed: int = 0,
) -> ClusteredBasis:
    """A :class:`ClusteredBasis` from probe ``states`` (``[N, o]``, or the base's features) and
    their responses ``R [N, D, M]`` (``pss.steering.probe``): k-means on the states' vector
    features, each cluster's Gram ``C_c = mean_{j in c} R_j R_j^T`` (paper Eq. 4 over the
    cluster), its top-k aligned to the global ``Vk [D, k]``."""
    x = _vector(gen, states)
    R = torch.as_tensor(responses, dtype=torch.float64)
    if R.ndim != 3 or len(R) != len(x):
        raise PSSError(
            f"fit_clusters: {len(x)} states but responses of shape {list(R.shape)} ([N, D, M])"
        )
    centroids, labels = kmeans(x, n_clusters, seed)
    ref = torch.as_tensor(np.asarray(Vk), dtype=torch.float64)
    grams = torch.stack([
        torch.einsum("nim,njm->ij", R[labels == c], R[labels == c]) / int((labels == c).sum())
        for c in range(len(centroids))
    ])  # fmt: skip
    U, energy = top_subspaces(grams, ref.shape[1])
    bases = aligned(U, ref)
    counts = np.bincount(labels, minlength=len(centroids))
    return ClusteredBasis(
        gen, centroids, bases.numpy(), {"counts": counts.tolist(), "energy": energy.tolist()}
    )


class LocalBasis:
    """The state's own top-k, measured at every decode (module docstring).

    The response is measured at ``draws [m, D]``, fixed prior noises drawn once from ``seed``,
    the same for every state, so the basis is a function of the state alone (the critic sees
    one meaning of ``z`` per state): ``C(s) = (1/m) sum_r R(s, w_r) R(s, w_r)^T``. Its top-k is
    aligned to the global ``V_k``; a state whose response is all zero keeps ``V_k``.

    ``method``: ``fd`` (``m (D + 1)`` decodes per state, any base) or ``jacobian`` (``m D``
    forward-mode dual decodes, a local torch base).
    """

    def __init__(
        self,
        gen: Generator,
        Vk: np.ndarray,
        draws: int = 2,
        delta: float = 0.05,
        method: str = "fd",
        seed: int = 0,
    ) -> None:
        if draws < 1:
            raise PSSError(f"field 'adapt_local_draws' must be >= 1, got {draws}")
        if method not in ("fd", "jacobian"):
            raise PSSError(
                f"field 'probe_method': a local basis measures each state by 'fd' or "
                f"'jacobian', got {method!r}"
            )
        self.gen, self.k, self.delta, self.method = gen, int(np.shape(Vk)[1]), delta, method
        self.ref = torch.as_tensor(np.asarray(Vk), dtype=torch.float64)
        g = np.random.default_rng(seed)
        self.draws = g.standard_normal((draws, gen.noise_dim)).astype(np.float32)
        self.decodes = 0
        """Decodes (or dual decodes) spent so far: the variant's cost."""
        self.last_energy: np.ndarray | None = None
        """``[B]`` share of each state's response energy its own top-k captured (last call)."""

    def controlled(self, obs: Any) -> torch.Tensor:
        states = base_inputs(self.gen, obs)
        n = len(next(iter(states.values()))) if isinstance(states, dict) else len(states)
        m, d = len(self.draws), self.gen.noise_dim
        reps = (
            {k: np.repeat(v, m, axis=0) for k, v in states.items()}
            if isinstance(states, dict)
            else np.repeat(states, m, axis=0)
        )
        w = np.tile(self.draws, (n, 1))
        if self.method == "jacobian":
            R = jacobian_responses(self.gen, reps, w)
            self.decodes += n * m * d
        else:
            R = response_matrices(self.gen, reps, w, self.delta)
            self.decodes += n * m * (d + 1)
        R = R.cpu().reshape(n, m, d, -1)
        C = torch.einsum("nrim,nrjm->nij", R, R) / m
        U, energy = top_subspaces(C, self.k)
        V = aligned(U, self.ref)
        dead = ~torch.isfinite(energy)
        if bool(dead.any()):  # no response to follow: keep the global directions
            V[dead] = self.ref
        self.last_energy = energy.numpy()
        return V.to(torch.float32).to(self.gen.device)
