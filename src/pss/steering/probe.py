"""The decoder-response probe (paper Sec. III-B, Eqs. fd, response, energy).

For N probe states ``s_j`` with one base noise ``w_j ~ N(0, I_D)`` each, forward differences along
every coordinate give the rows of the local response ``R_j [D, M]`` (M = H * A)::

    R_j[i, :] = (f(s_j, w_j + delta e_i) - f(s_j, w_j)) / delta                     (Eq. fd)

measured on the normalized, clamped chunk. The uncentred Gram matrix
``C = (1/N) sum_j R_j R_j^T`` is eigen-decomposed, eigenvalues sorted descending, and the
cumulative response energy ``E(k) = sum_{i<=k} lambda_i / sum_i lambda_i`` is compared with the
isotropic ``k / D``. All N (D + 1) decodes are batched (in chunks of ``max_batch`` rows).

Three methods (``method``, recorded in ``spectrum.json``):

- ``fd``: the forward differences above, N (D + 1) decodes, the reference;
- ``jacobian``: the exact Jacobian ``d f / d w`` at each ``w_j`` by forward-mode automatic
  differentiation (one dual decode of N D rows; a local torch base only). No step size, no
  truncation error, and no kink where a clamp saturates between ``w`` and ``w + delta e_i``;
- ``sketch``: for a black-box (served) base, ``2 + s + r`` decodes per state instead of
  ``D + 1`` (the base chunk is decoded with each of its two batches). Directional differences ``y = J g`` along ``s`` Gaussian directions per state
  estimate the output-side Gram ``E[y y^T] = E_j[J_j J_j^T]`` (same nonzero eigenvalues as C);
  its top ``r`` eigenvectors ``U`` pull back to noise directions ``E_j[J_j]^T U`` by least
  squares of ``U^T y`` on ``g``. In the subspace they span, a Rayleigh-Ritz
  step with ``r`` more directional differences per state gives the compressions ``V^T C V``,
  whose eigenvectors are the basis. The mean ``||J g||^2`` estimates ``tr(C)`` (Hutchinson);
  the eigenvalues beyond ``r`` are unresolved, and the trace left over is spread evenly over
  them, capped at the last Ritz value so that the order holds (stated in ``spectrum.json``). Its error against ``fd`` grows with ``D / (N s)``;
  ``benchmarks/probe.py`` measures it.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.autograd.forward_ad as fwad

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
    if _n_states(states) != n:
        raise PSSError(f"probe: {_n_states(states)} states but {n} base noises")
    # Row block j: [w_j, w_j + delta e_1, ..., w_j + delta e_D], the coordinate directions
    eye = torch.eye(d, device=gen.device).expand(n, d, d)
    return decode_along(gen, states, w, eye, delta, max_batch)


PROBE_METHODS = ("fd", "jacobian", "sketch")
"""What ``pss probe --method`` accepts (module docstring)."""


def _rows(states: Any, reps: int, device: torch.device) -> Any:
    """Each state repeated ``reps`` times in a row, as decode rows (an array or a dict)."""
    if isinstance(states, Mapping):
        return {k: np.repeat(np.asarray(v), reps, axis=0) for k, v in states.items()}
    s = torch.as_tensor(states, dtype=torch.float32, device=device)
    return s.repeat_interleave(reps, 0)


def _n_states(states: Any) -> int:
    return len(next(iter(states.values()))) if isinstance(states, Mapping) else len(states)


def _take(rows: Any, part: slice) -> Any:
    return {k: v[part] for k, v in rows.items()} if isinstance(rows, Mapping) else rows[part]


def decode_along(
    gen: Generator,
    states: Any,
    base_noise: torch.Tensor,
    directions: torch.Tensor,
    delta: float,
    max_batch: int = 8192,
) -> torch.Tensor:
    """Directional differences ``[N, m, M]`` (float64): ``(f(s_j, w_j + delta d) - f(s_j, w_j))
    / delta`` for each of the ``m`` directions ``directions [N, m, D]`` of state j, all
    ``N (m + 1)`` decodes batched."""
    n, m, d = directions.shape
    w = base_noise.to(torch.float32)
    noise = torch.cat([w[:, None, :], w[:, None, :] + delta * directions.to(w)], 1)
    flat_w = noise.reshape(n * (m + 1), d)
    flat_s = _rows(states, m + 1, gen.device)
    outs = [
        gen.decode(_take(flat_s, slice(i, i + max_batch)), flat_w[i : i + max_batch]).reshape(
            -1, gen.horizon * gen.action_dim
        )
        for i in range(0, flat_w.shape[0], max_batch)
    ]
    chunks = torch.cat(outs).double().reshape(n, m + 1, -1)
    return (chunks[:, 1:, :] - chunks[:, :1, :]) / delta


def jacobian_responses(
    gen: Generator,
    states: Any,
    base_noise: np.ndarray | torch.Tensor,
    max_batch: int = 8192,
) -> torch.Tensor:
    """The exact responses ``R [N, D, M]`` (float64): ``R_j[i] = d f(s_j, w) / d w_i`` at
    ``w_j``, by forward-mode automatic differentiation (one tangent per noise coordinate, the
    rows of one state batched as a finite-difference probe's are). A local torch base only."""
    inputs = getattr(gen, "_inputs", None)
    decode = getattr(gen, "_decode", None)
    if inputs is None or decode is None:
        raise PSSError(
            "field 'method': 'jacobian' differentiates a local torch base; a served base has no "
            "gradients here (use 'fd' or 'sketch')"
        )
    w = torch.as_tensor(base_noise, dtype=torch.float32)
    n, d = w.shape
    if _n_states(states) != n:
        raise PSSError(f"probe: {_n_states(states)} states but {n} base noises")
    per = max(1, max_batch // d)  # states per dual decode
    eye = torch.eye(d, device=gen.device)
    parts = []
    for j in range(0, n, per):
        sl = slice(j, min(j + per, n))
        b = sl.stop - sl.start
        obs, noise = inputs(_rows(_take(states, sl), d, gen.device), w[sl].repeat_interleave(d, 0))
        with torch.no_grad(), fwad.dual_level():
            out = decode(obs, fwad.make_dual(noise, eye.repeat(b, 1)))
            parts.append(fwad.unpack_dual(out).tangent.reshape(b, d, -1).double())
    return torch.cat(parts)


def _spectrum_of(C: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Descending eigen-decomposition of a symmetric ``C``, each eigenvector's sign fixed
    (largest-magnitude entry positive) so bases are reproducible."""
    lam, V = torch.linalg.eigh(C.cpu())
    order = torch.argsort(lam, descending=True)
    lam, V = lam[order].numpy(), V[:, order].numpy()
    signs = np.sign(V[np.abs(V).argmax(axis=0), np.arange(V.shape[1])])
    return lam, V * np.where(signs == 0, 1.0, signs)


def sketch_spectrum(
    gen: Generator,
    states: Any,
    base_noise: np.ndarray | torch.Tensor,
    delta: float = 0.05,
    k: int = 8,
    directions: int = 64,
    ritz: int | None = None,
    seed: int = 0,
    max_batch: int = 8192,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """``(eigenvalues [D], eigenvectors [D, D], gram [D, D], facts)`` of the sketched probe
    (module docstring): ``directions`` Gaussian directional differences per state, then a
    Rayleigh-Ritz step in the top ``ritz`` (default ``min(D, 2k)``) eigenvectors of the sketch."""
    w = torch.as_tensor(base_noise, dtype=torch.float32, device=gen.device)
    n, d = w.shape
    # at most M Ritz directions: the output-side Gram has rank M at most
    r = min(d, gen.horizon * gen.action_dim, 2 * k if ritz is None else ritz)
    if directions < 1 or not 1 <= r <= d:
        raise PSSError(
            f"field 'directions' must be >= 1 and 'ritz' in [1, D={d}], got {directions}, {r}"
        )
    g = torch.Generator().manual_seed(int(seed))
    G = torch.randn(n, directions, d, generator=g).double()
    Y = decode_along(gen, states, w, G.to(gen.device), delta, max_batch).cpu()  # [n, s, M]
    trace = float((Y**2).sum(-1).mean())  # E ||J g||^2 = tr(C) (Hutchinson)
    # the output side first: E[y y^T] = E_j[J_j J_j^T], whose top eigenvectors U are well
    # estimated from n s samples of y = J g; then the noise directions that move the chunk
    # along U, B = E_j[J_j]^T U, by least squares of U^T y on g over all samples (the
    # cross-covariance E[g y^T] U estimates the same, with more variance), orthonormalized:
    # the subspace the Rayleigh-Ritz step refines
    ys, gs = Y.reshape(-1, Y.shape[-1]), G.reshape(-1, d)
    _, U = _spectrum_of(ys.T @ ys / len(ys))
    target = ys @ torch.from_numpy(np.ascontiguousarray(U[:, :r]))
    B = torch.linalg.lstsq(gs, target, driver="gelsd").solution  # [D, r], min-norm if n s < D
    V0, _ = np.linalg.qr(B.numpy())
    V = torch.from_numpy(np.ascontiguousarray(V0[:, :r]))
    A = decode_along(
        gen, states, w, V.T[None].expand(n, r, d).to(gen.device), delta, max_batch
    ).cpu()  # [n, r, M]: J V, exact compressions up to the step's truncation
    CV = torch.einsum("nam,nbm->ab", A, A) / n
    lam_r, U = _spectrum_of(0.5 * (CV + CV.T))
    Vr = V.numpy() @ U  # the Ritz vectors, [D, r]
    rest = max(trace - float(lam_r.sum()), 0.0)
    tail = min(rest / max(d - r, 1), float(lam_r[-1]))  # never above a resolved eigenvalue
    lam = np.concatenate([lam_r, np.full(d - r, tail)])
    # an orthonormal completion of the Ritz vectors (their order beyond r carries no meaning)
    Q, _ = np.linalg.qr(
        np.concatenate([Vr, np.random.default_rng(seed).standard_normal((d, d - r))], 1)
    )
    Q[:, :r] = Vr
    gram = (Vr * lam_r) @ Vr.T + tail * (np.eye(d) - Vr @ Vr.T)
    facts = {
        "directions": int(directions),
        # N s >= D: the pooled directions span the noise space, so the least squares above
        # recovers the noise directions; below it the basis is confined to their span
        "pooled_directions": int(n * directions),
        "ritz": int(r),
        "trace_estimate": trace,
        "unresolved": "eigenvalues beyond 'ritz' share the trace left over evenly, capped at "
        "the last Ritz value",
    }
    return lam, Q, gram, facts


def response_spectrum(
    gen: Generator,
    states: np.ndarray | torch.Tensor | Mapping[str, np.ndarray],
    base_noise: np.ndarray | torch.Tensor,
    delta: float = 0.05,
    max_batch: int = 8192,
    checkpoint_hash: str = "",
    method: str = "fd",
    k: int = 8,
    directions: int = 64,
    seed: int = 0,
) -> ResponseSpectrum:
    """Gram matrix ``C = (1/N) sum_j R_j R_j^T`` and its descending eigen-decomposition, by
    ``method`` (``fd``, ``jacobian`` or ``sketch``; module docstring). ``meta`` records the
    method and its decodes."""
    t0 = time.time()
    n, d = int(np.shape(base_noise)[0]), int(np.shape(base_noise)[1])
    if method == "sketch":
        lam, V, C, facts = sketch_spectrum(
            gen, states, base_noise, delta, k, directions, None, seed, max_batch
        )
        meta = {
            "method": "sketch",
            "decodes": n * (1 + directions) + n * (1 + facts["ritz"]),
            **facts,
        }
        return ResponseSpectrum(lam, V, C, n, float(delta), checkpoint_hash, time.time() - t0, meta)
    if method == "jacobian":
        R = jacobian_responses(gen, states, base_noise, max_batch)
        meta = {"method": "jacobian", "decodes": n * d, "decodes_are": "forward-mode dual decodes"}
    elif method == "fd":
        R = response_matrices(gen, states, base_noise, delta, max_batch)
        meta = {"method": "fd", "decodes": n * (d + 1)}
    else:
        raise PSSError(f"field 'method' must be one of {', '.join(PROBE_METHODS)}, got {method!r}")
    C = torch.einsum("nim,njm->ij", R, R) / R.shape[0]
    C = 0.5 * (C + C.T)
    lam, V = _spectrum_of(C)
    return ResponseSpectrum(
        lam,
        V,
        C.cpu().numpy(),
        int(R.shape[0]),
        float(delta),
        checkpoint_hash,
        time.time() - t0,
        meta,
    )
