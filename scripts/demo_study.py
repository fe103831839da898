"""Short seeded runs on the built-in Fetch pick-and-place base to find settings that lift it
(issue 4, `make demo`). Each variant overrides the fetch preset; results go to outputs/study/
and a table is appended to docs/demo_study.md.

    .venv/bin/python scripts/demo_study.py VARIANT [VARIANT ...] [--steps 30000] [--seed 0]
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import time
from pathlib import Path

from pss.experiments.runner import train
from pss.learning.presets import fetch_preset

VARIANTS: dict[str, dict] = {
    # the SPEC section 4 recipe: LN+Tanh 256x3, alpha0 = 1, target entropy 0, -1/step, ends on success
    "recipe": {},
    "no-end": {"end_on_success": False},
    "no-backup": {"sac": {"backup_entropy": False}},
    "alpha0.1": {"sac": {"init_temperature": 0.1}},
    "no-end-alpha0.1": {"end_on_success": False, "sac": {"init_temperature": 0.1}},
    "no-backup-utd16": {"sac": {"backup_entropy": False}, "updates_per_vector_step": 16.0},
    "no-backup-b1": {"sac": {"backup_entropy": False}, "bound": 1.0},
    "no-backup-k4": {"sac": {"backup_entropy": False}, "k": 4},
    "no-backup-full": {"sac": {"backup_entropy": False}, "mode": "full"},
    "recipe-full": {"mode": "full"},
    "no-end-full": {"end_on_success": False, "mode": "full"},
    "no-backup-tent-8": {"sac": {"backup_entropy": False, "target_entropy": -8.0}},
    "no-backup-warm1500": {"sac": {"backup_entropy": False}, "warmup_steps": 1500},
}


def build(name: str, steps: int, seed: int, family: str):
    over = dict(VARIANTS[name])
    sac_over = over.pop("sac", {})
    base = fetch_preset(family, over.get("mode", "pss"))
    cfg = dataclasses.replace(base, sac=dataclasses.replace(base.sac, **sac_over), **over)
    return dataclasses.replace(
        cfg,
        total_env_steps=steps,
        eval_every=steps // 3,
        eval_episodes=50,
        seed=seed,
        updates_per_vector_step=over.get("updates_per_vector_step", 8.0),
        run_dir=Path(f"outputs/study/{family}-{name}-s{seed}"),
        name=name,
        progress=False,
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("variants", nargs="+")
    ap.add_argument("--steps", type=int, default=30_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--family", default="diffusion")
    args = ap.parse_args()
    for v in args.variants:
        cfg = build(v, args.steps, args.seed, args.family)
        t0 = time.time()
        out = train(cfg)
        rows = list(csv.DictReader(open(out / "evals.csv")))
        curve = " → ".join(f"{float(r['success_rate']):.2f}" for r in rows)
        last = [json.loads(x) for x in open(out / "metrics.jsonl") if '"train"' in x][-1]
        line = (
            f"| {args.family} | {v} | {json.dumps(VARIANTS[v])} | {cfg.updates_per_vector_step:g} upd/vector step, k {cfg.k}, b {cfg.bound} | "
            f"{args.steps:,} | {args.seed} | {curve} | α {last.get('train/alpha', float('nan')):.3f}, "
            f"H {last.get('train/entropy', float('nan')):.1f}, critic {last.get('train/critic_loss', float('nan')):.2f}, "
            f"Q {last.get('train/q', float('nan')):.2f} | {(time.time() - t0) / 60:.1f} |"
        )
        with open("docs/demo_study.md", "a") as f:
            f.write(line + "\n")
        print(line, flush=True)


if __name__ == "__main__":
    main()
