"""The frozen base on every evaluation's own episodes: a control for a curve's shape.

A run's ``index``-th evaluation plays the episodes of ``eval_seeds(cfg, index)``, the same for
every run of that seed. If those starts are harder at one index than another, every run's curve
dips there whatever it learned. This evaluates the frozen base (prior noise) on each index's
episodes and writes ``base_by_eval.csv`` beside the runs, so the diagnosis table can show the
actor's success against the base's on the same starts.

    .venv/bin/python scripts/base_by_evaluation.py docs/campaign/can-flow-diagnosis/baseline-s0
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import torch


def main(run_dir: str) -> int:
    from pss.experiments.evaluate import evaluate, generator_policy
    from pss.experiments.runner import eval_seeds
    from pss.learning.build import load_base
    from pss.learning.run_folder import load_run_config

    run = Path(run_dir)
    cfg = load_run_config(run)
    torch.set_num_threads(1)
    gen, _ = load_base(cfg, torch.device("cpu"))
    with open(run / "evals.csv") as f:
        steps = [int(r["env_steps"]) for r in csv.DictReader(f)]
    out = run.parent / "base_by_eval.csv"
    done = set()
    if out.exists():  # resumable: indices already measured are kept
        with open(out) as f:
            done = {int(r["index"]) for r in csv.DictReader(f)}
    new = not out.exists()
    with open(out, "a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(["index", "env_steps", "success_rate", "n_episodes", "mean_length"])
        for index, step in enumerate(steps):
            if index in done:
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
    sys.exit(main(sys.argv[1]))
