"""Temporal aggregation of overlapping action chunks on one integer control-step clock (docs/robot.md).

Every action has an intended control step ``n`` (time ``t0 + n * period``). A chunk computed
from an observation taken at time ``t_obs`` intends its point ``i`` for ``t_obs + i * period``;
fractional offsets against the grid are linearly interpolated onto it, and a grid step that falls
after the last point (within one period) holds that point. Points whose step has
already passed when the chunk arrives are discarded (two of them at ~300 ms latency against
200 ms waypoints). For a command step, the predictions ``a_i`` for it are weighted against the
newest ``a_new`` by ``exp(5 cos(a_i, a_new))``, in normalized action space, with the gripper
dimension(s) left out of the cosine and of the average (the newest prediction's gripper command
is used). Chunks carry the episode epoch they were computed in, and the buffer only accepts the
current one, so nothing computed before a reset ever executes. The effective sample size of the
weights, ``(sum w)^2 / sum w^2``, is reported with every command.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Command:
    action: np.ndarray
    """``[A]`` the aggregated action."""
    n_predictions: int
    ess: float
    """Effective sample size of the aggregation weights (1 when one prediction)."""


def aggregation_weights(
    preds: np.ndarray, newest: np.ndarray, keep: np.ndarray, temperature: float = 5.0
) -> np.ndarray:
    """``exp(temperature * cos(a_i, a_new))`` over the kept (non-gripper) dimensions, ``[n]``."""
    a = preds[:, keep]
    b = newest[keep]
    na = np.linalg.norm(a, axis=1)
    nb = np.linalg.norm(b)
    cos = np.where((na > 1e-8) & (nb > 1e-8), (a @ b) / np.maximum(na * nb, 1e-12), 1.0)
    return np.exp(temperature * cos)


class TemporalAggregator:
    def __init__(
        self,
        action_dim: int,
        period_s: float,
        gripper_dims: tuple[int, ...] | None = None,
        temperature: float = 5.0,
        aggregate: bool = True,
    ) -> None:
        self.action_dim, self.period = int(action_dim), float(period_s)
        g = (action_dim - 1,) if gripper_dims is None else tuple(gripper_dims)
        self.gripper = np.zeros(action_dim, bool)
        self.gripper[list(g)] = True
        self.temperature = float(temperature)
        self.aggregate = bool(aggregate)
        """False: the newest chunk's prediction only (the ablation of aggregation)."""
        self.epoch = 0
        self.t0 = 0.0
        self._preds: dict[int, list[tuple[int, np.ndarray]]] = defaultdict(list)
        self.dropped_passed = 0
        self.dropped_epoch = 0

    def start_episode(self, epoch: int, t0: float) -> None:
        """A new episode: a new epoch and step 0 at clock time ``t0``; the buffer is emptied."""
        self.epoch, self.t0 = int(epoch), float(t0)
        self._preds.clear()

    def step_of(self, t: float) -> float:
        return (t - self.t0) / self.period

    def add_chunk(
        self, chunk: np.ndarray, t_obs: float, epoch: int, chunk_id: int, current_step: int
    ) -> dict[str, int]:
        """Insert a chunk ``[H, A]`` computed from an observation at clock time ``t_obs``.

        Returns what happened to its points: ``added`` grid steps, ``passed`` (intended before
        ``current_step``), ``stale_epoch`` (1 when the whole chunk was from an earlier epoch).
        """
        chunk = np.asarray(chunk, np.float64)
        if epoch != self.epoch:
            self.dropped_epoch += 1
            return {"added": 0, "passed": 0, "stale_epoch": 1}
        s0 = self.step_of(t_obs)  # fractional step of point 0
        H = len(chunk)
        first = math.ceil(s0 - 1e-9)
        # the grid steps the chunk's span reaches; a step that falls inside the span's last
        # period (after the last point, when the offset is fractional) holds the last point
        # rather than losing it
        last = math.ceil(s0 + H - 1 - 1e-9)
        added = passed = 0
        for n in range(first, last + 1):
            x = n - s0  # position in chunk indices, in [0, H)
            i = min(int(math.floor(x + 1e-9)), H - 1)
            frac = x - i
            a = (
                chunk[i]
                if frac < 1e-9 or i + 1 >= H
                else (1 - frac) * chunk[i] + frac * chunk[i + 1]
            )
            if n < current_step:
                passed += 1
                continue
            self._preds[n].append((chunk_id, a))
            added += 1
        self.dropped_passed += passed
        return {"added": added, "passed": passed, "stale_epoch": 0}

    def command(self, step: int) -> Command | None:
        """The aggregated action for control ``step`` (None when no prediction covers it)."""
        for old in [k for k in self._preds if k < step]:
            del self._preds[old]
        preds = self._preds.get(step)
        if not preds:
            return None
        newest_id, newest = max(preds, key=lambda p: p[0])
        if not self.aggregate:
            return Command(newest.copy(), 1, 1.0)
        A = np.stack([a for _, a in preds])
        w = aggregation_weights(A, newest, ~self.gripper, self.temperature)
        out = newest.copy()
        out[~self.gripper] = (w[:, None] * A[:, ~self.gripper]).sum(0) / w.sum()
        return Command(out, len(preds), float(w.sum() ** 2 / (w**2).sum()))
