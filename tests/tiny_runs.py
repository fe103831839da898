"""What the exact-equality tests share: a seconds-long `pss train` setting on Fetch, and a run's
evals.csv without its wall-clock column (the only figure two equal runs may differ in)."""

from __future__ import annotations

from pathlib import Path

TINY_TRAIN = [
    "--n-envs", "2", "--total-env-steps", "320", "--eval-every", "160", "--eval-episodes", "4",
    "--eval-n-envs", "2", "--warmup-steps", "5", "--updates-per-vector-step", "1",
    "--sac.hidden", "16", "16", "--sac.batch-size", "16", "--probe-n", "8",
    "--replay-capacity", "5000", "--no-progress", "--device", "cpu",
]  # fmt: skip


def evals_without_wall(run: Path) -> list[list[str]]:
    """evals.csv's rows, the wall_s column left out."""
    rows = [r.split(",") for r in (Path(run) / "evals.csv").read_text().splitlines()]
    wall = rows[0].index("wall_s")
    return [r[:wall] + r[wall + 1 :] for r in rows]
