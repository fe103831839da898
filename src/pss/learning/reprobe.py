"""The re-probed steering basis (``adapt = "reprobe"``, docs/adaptive.md).

PSS measures the response Gram once, over states of the frozen policy (paper Eq. 4), and keeps
its basis; as SAC moves the policy, the states it visits move away from those. A re-probe
measures the Gram again every ``adapt_every`` env steps over the newest ``adapt_states``
replay states, with fresh prior noises, and steers along its top-k from then on:

- the new top-k is aligned to the current basis by orthogonal Procrustes
  (``pss.steering.adaptive.aligned``), so each of the actor's outputs keeps, as far as the two
  spans overlap, the direction it had: the actor is not reset, and its next action at a state
  moves the chunk nearly as its last one did, plus what the new span adds;
- the replay keeps each transition's full latent ``w`` beside its ``z``, and every stored action
  is re-expressed in the new basis, ``z = clip(V_k^T w, -b, b)`` (no transition is thrown
  away). The critic's targets then read the new coordinates of what was executed; the part of
  ``w`` outside the new span plays the resampled complement, as it does for any PSS decode.

The current basis and the re-probe count go into every checkpoint, so a resumed run steers
along the basis it had (``Learner.checkpoint``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from pss.generators.base import base_inputs
from pss.rl.replay import obs_numpy
from pss.steering.adaptive import aligned
from pss.steering.basis import SteeringBasis
from pss.steering.probe import response_spectrum
from pss.utils.common import derive_seed


@dataclass
class Reprobe:
    """When and how the basis is re-estimated; ``count`` and ``next_at`` are checkpointed."""

    every: int
    """Env steps between re-probes."""
    states: int
    """Newest replay states each re-probe measures."""
    delta: float
    method: str
    seed: int
    next_at: int = 0
    """Env-step count at which the next re-probe is due: the first at ``every`` env steps from
    the start, or at the first step after the warm-up if that ends later (no re-probe measures
    the prior's own states); then ``every`` after the last."""
    count: int = 0

    def state(self) -> dict[str, int]:
        return {"next_at": self.next_at, "count": self.count}

    def load_state(self, st: dict[str, Any]) -> None:
        self.next_at, self.count = int(st["next_at"]), int(st["count"])


def reprobed_basis(
    gen: Any, obs: Any, current: SteeringBasis, rp: Reprobe
) -> tuple[SteeringBasis, dict[str, float]]:
    """``(new basis, facts)``: the Gram over the replay observations ``obs`` (SAC's view;
    the base's own features are read from it), its top-k aligned to ``current``'s. ``facts``
    are what the metrics line records: the principal angles between the old and new spans,
    the energy each captures of the new Gram, the decodes and the seconds."""
    t0 = time.perf_counter()
    states = base_inputs(gen, obs_numpy(obs))
    n = len(next(iter(states.values()))) if isinstance(states, dict) else len(states)
    g = np.random.default_rng(derive_seed(rp.seed, "reprobe", rp.count))
    w = g.standard_normal((n, gen.noise_dim)).astype(np.float32)
    sp = response_spectrum(
        gen, states, w, rp.delta, method=rp.method, k=current.k,
        checkpoint_hash=current.checkpoint_hash, seed=derive_seed(rp.seed, "reprobe-sketch", rp.count),
    )  # fmt: skip
    k = current.k
    old = torch.as_tensor(current.Vk, dtype=torch.float64)
    new = torch.as_tensor(sp.eigenvectors, dtype=torch.float64)
    top = aligned(new[:, :k], old)
    V = torch.cat([top, new[:, k:]], 1).numpy()  # the rest keeps its order: orthonormal still
    basis = SteeringBasis(
        np.ascontiguousarray(V), k, "top", sp, current.checkpoint_hash, current.seed,
        {"reprobe": rp.count + 1},
    )  # fmt: skip
    C = torch.as_tensor(sp.gram, dtype=torch.float64)
    tr = float(torch.trace(C))
    cos = torch.linalg.svdvals(old.T @ top).clamp(0.0, 1.0)
    angles = torch.rad2deg(torch.arccos(cos))
    facts = {
        "adapt/reprobe": float(rp.count + 1),
        "adapt/energy_new": float(torch.trace(top.T @ C @ top)) / tr if tr > 0 else float("nan"),
        "adapt/energy_old": float(torch.trace(old.T @ C @ old)) / tr if tr > 0 else float("nan"),
        "adapt/largest_angle_deg": float(angles.max()),
        "adapt/mean_angle_deg": float(angles.mean()),
        "adapt/states": float(n),
        "adapt/decodes": float(sp.meta.get("decodes", 0)),
        "adapt/seconds": time.perf_counter() - t0,
    }
    return basis, facts
