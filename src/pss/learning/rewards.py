"""The reward a transition stores, and the check that its shift outweighs the entropy bonus.

One formula serves both loops: a query's raw reward is the sum of the task's sparse rewards over
the low-level actions it executed (1 per step while the task is solved), and the stored reward is

    r = reward_scale * (raw + reward_offset * executed_steps)

(DSRL's "success - 1" with the defaults offset -1, scale 1; docs/learning.md). The simulated
runner sums ``raw`` over a chunk's steps; the robot session counts a labelled success as 1 per
waypoint of its last block.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pss.learning.config import TrainConfig


@dataclass(frozen=True)
class RewardShaping:
    """``r = scale * (raw + offset * executed_steps)`` per transition (the module docstring)."""

    offset: float = -1.0
    scale: float = 1.0

    def __call__(self, raw: np.ndarray | float, executed_steps: np.ndarray | int) -> np.ndarray:
        raw = np.asarray(raw, np.float64)
        steps = np.asarray(executed_steps, np.float64)
        return self.scale * (raw + self.offset * steps)


def reward_shaping(cfg: TrainConfig) -> RewardShaping:
    """The run's reward formula (``reward_offset``, ``reward_scale``)."""
    return RewardShaping(cfg.reward_offset, cfg.reward_scale)


def shaped_reward(
    cfg: TrainConfig, raw: np.ndarray | float, executed_steps: np.ndarray | int
) -> np.ndarray:
    """``reward_scale * (raw + reward_offset * executed_steps)`` per transition ``[n]``."""
    return reward_shaping(cfg)(raw, executed_steps)


def survival_margin(cfg: TrainConfig, horizon: int, alpha: float, entropy: float) -> float:
    """Per-query penalty minus the entropy bonus entering the target (docs/learning.md).

    With a reward shifted by ``reward_offset`` per low-level step, ending an episode (on success)
    forfeits ``alpha * entropy`` per query that the backup would otherwise collect; when that
    exceeds the ``-reward_scale * reward_offset * horizon`` penalty of continuing, the actor
    learns to avoid success. A positive margin means no such "survival bonus". ``entropy`` is
    in the unit box, as SAC's log pi is.
    """
    penalty = -cfg.reward_scale * cfg.reward_offset * horizon
    return penalty - alpha * entropy * int(cfg.sac.backup_entropy)


def survival_warning(cfg: TrainConfig, horizon: int, alpha: float, entropy: float) -> str | None:
    """A warning when episodes end on success and the entropy bonus outweighs the per-query
    penalty (the actor would learn to avoid success); None when there is no such incentive."""
    if not cfg.end_on_success:
        return None
    m = survival_margin(cfg, horizon, alpha, entropy)
    if m >= 0:
        return None
    return (
        f"survival bonus: training episodes end on success and alpha * entropy "
        f"({alpha:.2f} x {entropy:.1f} nats) exceeds the per-query penalty "
        f"({-cfg.reward_scale * cfg.reward_offset * horizon:.1f}) by {-m:.1f}: the actor may learn "
        "to avoid success (docs/learning.md); use --no-end-on-success (DSRL's rule), a smaller "
        "--sac.init-temperature or a larger penalty"
    )
