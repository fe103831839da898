"""Steering bases: which noise directions SAC controls (paper Sec. III-B, Eq. pss).

A basis is an orthonormal ``V [D, D]`` whose first k columns ``V_k`` are controlled and whose
remaining columns ``V_perp`` are filled with fresh prior noise at every decode::

    w = V_k z + V_perp eps,   eps ~ N(0, I_{D-k})                                   (Eq. pss)

Kinds: ``top`` (leading response eigenvectors), ``least`` (smallest), ``random`` (a
Haar-distributed orthonormal frame, seeded) and ``top`` with k = D (full control in the rotated
eigenbasis: a rotated box, not the same as full latent).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from pss.errors import PSSError
from pss.steering.probe import ResponseSpectrum

BasisKind = Literal["top", "random", "least"]


def haar_orthogonal(d: int, rng: np.random.Generator) -> np.ndarray:
    """A ``[d, d]`` orthogonal matrix drawn from the Haar measure (QR of a Gaussian matrix with
    the signs of R's diagonal folded into Q, Mezzadri 2007)."""
    a = rng.normal(size=(d, d))
    q, r = np.linalg.qr(a)
    return q * np.sign(np.diag(r))


@dataclass(frozen=True)
class SteeringBasis:
    """``V [D, D]`` orthonormal; columns ``[:k]`` controlled, ``[k:]`` resampled."""

    V: np.ndarray
    k: int
    kind: BasisKind
    spectrum: ResponseSpectrum | None = None
    checkpoint_hash: str = ""
    seed: int = 0
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        d = self.V.shape[0]
        if self.V.shape != (d, d):
            raise PSSError(f"basis matrix must be square [D, D], got {self.V.shape}")
        if not 1 <= self.k <= d:
            raise PSSError(f"field 'k' must be in [1, D={d}], got {self.k}")
        if not np.isfinite(self.V).all():  # a NaN comparison is False: test finiteness first
            raise PSSError("basis matrix holds NaN or infinite values")
        if np.abs(self.V.T @ self.V - np.eye(d)).max() > 1e-5:
            raise PSSError("basis matrix is not orthonormal")

    @property
    def dim(self) -> int:
        return int(self.V.shape[0])

    @property
    def Vk(self) -> np.ndarray:
        return self.V[:, : self.k]

    @property
    def Vperp(self) -> np.ndarray:
        return self.V[:, self.k :]

    def torch_parts(self, device: torch.device | str) -> tuple[torch.Tensor, torch.Tensor]:
        """``(V_k^T [k, D], V_perp^T [D-k, D])`` as float32 tensors (row-major for ``z @ V_k^T``)."""
        return (
            torch.as_tensor(self.Vk.T.copy(), dtype=torch.float32, device=device),
            torch.as_tensor(self.Vperp.T.copy(), dtype=torch.float32, device=device),
        )

    # io ---------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        from pss.utils.common import save_npz

        sp = self.spectrum
        save_npz(
            path,
            V=self.V,
            k=self.k,
            kind=self.kind,
            checkpoint_hash=self.checkpoint_hash,
            seed=self.seed,
            eigenvalues=sp.eigenvalues if sp else np.zeros(0),
            eigenvectors=sp.eigenvectors if sp else np.zeros((0, 0)),
            gram=sp.gram if sp else np.zeros((0, 0)),
            n_states=sp.n_states if sp else 0,
            delta=sp.delta if sp else 0.0,
        )

    @classmethod
    def load(
        cls, path: str | Path, expect_hash: str | None = None, expect_dim: int | None = None
    ) -> SteeringBasis:
        """Load a basis; refuse one made for another checkpoint or noise dimension."""
        from pss.utils.common import load_npz

        path = Path(path)
        keys = ("V", "k", "kind", "checkpoint_hash", "seed", "eigenvalues", "eigenvectors", "gram")
        f = load_npz(path, "basis file", keys)
        bad = [
            k for k in ("V", "eigenvalues", "eigenvectors", "gram") if not np.isfinite(f[k]).all()
        ]
        if bad:
            raise PSSError(
                f"basis file '{path}' holds NaN or infinite values in {bad}; expected the basis.npz "
                "pss probe writes (probe again, or delete a damaged copy in a run folder)"
            )
        try:
            V = np.asarray(f["V"], np.float64)
            spec = None
            if f["eigenvalues"].size:
                spec = ResponseSpectrum(
                    f["eigenvalues"],
                    f["eigenvectors"],
                    f["gram"],
                    int(f.get("n_states", 0)),
                    float(f.get("delta", 0.0)),
                    str(f["checkpoint_hash"]),
                )
            kind = str(f["kind"])
            if kind not in ("top", "random", "least"):
                raise ValueError(f"kind {kind!r}")
            b = cls(V, int(f["k"]), kind, spec, str(f["checkpoint_hash"]), int(f["seed"]))  # type: ignore[arg-type]
        except (TypeError, ValueError, IndexError) as e:
            raise PSSError(
                f"basis file '{path}' is damaged ({e}); expected the basis.npz PSS writes"
            ) from None
        if expect_dim is not None and b.dim != expect_dim:
            raise PSSError(
                f"basis '{path}' is for noise dimension D={b.dim}, but the generator has D={expect_dim}"
            )
        if expect_hash and b.checkpoint_hash and b.checkpoint_hash != expect_hash:
            raise PSSError(
                f"basis '{path}' was probed on checkpoint {b.checkpoint_hash}, not on this one ({expect_hash}); "
                "run pss probe on this checkpoint"
            )
        return b


def make_basis(
    spectrum: ResponseSpectrum, k: int, kind: BasisKind = "top", seed: int = 0
) -> SteeringBasis:
    """Build a basis of ``kind`` with ``k`` controlled directions from a probe's spectrum."""
    d = spectrum.dim
    if not 1 <= k <= d:
        raise PSSError(f"field 'k' must be in [1, D={d}], got {k}")
    V = spectrum.eigenvectors
    if kind == "top":
        M = V
    elif kind == "least":
        M = np.concatenate([V[:, ::-1][:, :k], V[:, : d - k]], axis=1)
    elif kind == "random":
        M = haar_orthogonal(d, np.random.default_rng(seed))
    else:
        raise PSSError(f"unknown basis kind '{kind}'; known: top, random, least")
    return SteeringBasis(np.ascontiguousarray(M), k, kind, spectrum, spectrum.checkpoint_hash, seed)
