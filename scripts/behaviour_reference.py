"""Write (or check) the behaviour reference of a seeded `pss train` smoke run.

The run is `pss train diffusion-fetch-pick-place-pss` at a seconds-long size (flags below). Its
evaluations (without wall times) and the SAC metrics of every `train` log line are what a
refactor must leave unchanged; `tests/experiments/test_behaviour.py` reruns it and compares.

    python scripts/behaviour_reference.py tests/reference/train_smoke.json   # write
"""

from __future__ import annotations

import csv
import json
import sys
import tempfile
from pathlib import Path

FLAGS = [
    "--seed", "3",
    "--total-env-steps", "480",
    "--eval-every", "160",
    "--eval-episodes", "4",
    "--n-envs", "2",
    "--eval-n-envs", "2",
    "--warmup-steps", "10",
    "--updates-per-vector-step", "2",
    "--sac.hidden", "32", "32",
    "--sac.batch-size", "32",
    "--probe-n", "8",
    "--replay-capacity", "5000",
    "--log-every", "80",
    "--no-progress",
    "--device", "cpu",
]  # fmt: skip
PRESET = "diffusion-fetch-pick-place-pss"


def run_smoke(run_dir: Path) -> dict:
    """Run the smoke configuration into ``run_dir``; its evaluations and train metrics."""
    from pss.cli import main

    rc = main(["train", PRESET, *FLAGS, "--run-dir", str(run_dir)])
    if rc != 0:
        raise SystemExit(f"pss train exited {rc}")
    evals = [
        {k: v for k, v in row.items() if k != "wall_s"}
        for row in csv.DictReader(open(run_dir / "evals.csv"))
    ]
    train = []
    for line in open(run_dir / "metrics.jsonl"):
        rec = json.loads(line)
        if rec.get("event") in ("train", "init"):
            train.append(
                {k: v for k, v in rec.items() if k not in ("time",) and not k.startswith("time/")}
            )
    return {"command": f"pss train {PRESET} " + " ".join(FLAGS), "evals": evals, "train": train}


if __name__ == "__main__":
    out = Path(sys.argv[1])
    with tempfile.TemporaryDirectory() as d:
        ref = run_smoke(Path(d) / "run")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(ref, indent=1) + "\n")
    print(f"wrote {out}: {len(ref['evals'])} evaluations, {len(ref['train'])} log lines")
