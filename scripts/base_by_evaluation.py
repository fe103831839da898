"""The frozen base on every evaluation's own episodes: a control for a curve's shape.

A run's ``index``-th evaluation plays the episodes of ``eval_seeds(cfg, index)``, the same for
every run of that seed. If those starts are harder at one index than another, every run's curve
dips there whatever it learned. This evaluates the frozen base (prior noise) on each index's
episodes and writes ``base_by_eval-s<seed>.csv`` beside the runs (the starts are the seed's, the
same for every run of it), so a table can show the actor's success against the base's on the
same starts. ``--last N`` measures only the last N evaluations (a final window). ``--planned``
takes the evaluations the run's configuration plans (every ``eval_every`` env steps up to
``total_env_steps``) instead of those in its ``evals.csv``, so the base on a final window's
starts can be measured while the run is still training.

    .venv/bin/python scripts/base_by_evaluation.py docs/campaign/can-flow-diagnosis/baseline-s0
    .venv/bin/python scripts/base_by_evaluation.py docs/campaign/can-flow-confirm/pss-s10 --last 3
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import torch


def planned_steps(cfg) -> list[int]:
    """The env-step counts of a run's planned evaluations, in index order (the runner's
    schedule: at 0 when ``eval_at_start``, then every ``eval_every`` up to the budget)."""
    first = 0 if cfg.eval_at_start else cfg.eval_every
    return list(range(first, cfg.total_env_steps + 1, cfg.eval_every))


def main(run_dir: str, last: int | None = None, planned: bool = False) -> int:
    from pss.experiments.evaluate import evaluate, generator_policy
    from pss.experiments.runner import eval_seeds
    from pss.learning.build import load_base
    from pss.learning.run_folder import load_run_config

    run = Path(run_dir)
    cfg = load_run_config(run)
    torch.set_num_threads(1)
    gen, _ = load_base(cfg, torch.device("cpu"))
    if planned:
        steps = planned_steps(cfg)
    else:
        with open(run / "evals.csv") as f:
            steps = [int(r["env_steps"]) for r in csv.DictReader(f)]
    out = run.parent / f"base_by_eval-s{cfg.seed}.csv"
    first = 0 if last is None else max(0, len(steps) - last)
    done = set()
    if out.exists():  # resumable: evaluations already measured (index and env steps) are kept
        with open(out) as f:
            done = {(int(r["index"]), int(r["env_steps"])) for r in csv.DictReader(f)}
    new = not out.exists()
    with open(out, "a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(["index", "env_steps", "success_rate", "n_episodes", "mean_length"])
        for index, step in enumerate(steps):
            if (index, step) in done or index < first:
                continue
            ep_seed, policy_seed = eval_seeds(cfg, index)
            res = evaluate(
                cfg.task,
                generator_policy(gen, policy_seed),
                gen.horizon,
                gen.normalization,
                cfg.eval_episodes,
                n_envs=cfg.eval_n_envs,
                seed=ep_seed,
                progress=False,
            )
            w.writerow([index, step, f"{res.success_rate:.6f}", cfg.eval_episodes,
                        f"{res.mean_length:.2f}"])  # fmt: skip
            f.flush()
            print(f"evaluation {index} ({step} env steps): base {res.success_rate:.2f}", flush=True)
    gen.close()
    return 0


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir")
    ap.add_argument("--last", type=int, default=None, help="only the last N evaluations")
    ap.add_argument(
        "--planned",
        action="store_true",
        help="the evaluations the run's configuration plans, not those done so far",
    )
    a = ap.parse_args()
    sys.exit(main(a.run_dir, a.last, a.planned))
