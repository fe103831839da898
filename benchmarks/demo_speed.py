"""`make demo`'s PSS phase, before and after the learner's speed work, in one run.

The PSS phase of `pss demo` is `pss train diffusion-fetch-pick-place-pss` (probe + 30k env steps
of PSS-SAC with its evaluations). This script checks out a baseline revision into a git
worktree, then runs that phase from the baseline's source and from this checkout's, with the
same virtual environment, preset, seed and one learner thread each. By default the two run at
the same time, one per core, so a burst of load on a shared machine hits both alike
(``--sequential`` runs them back to back). It prints a table of wall time, the final evaluation
and the ratio.

    python benchmarks/demo_speed.py [--baseline 503dac4~1] [--steps 30000] [--seed 0]
                                    [--sequential] [--out docs/bench_demo_cpu.md]

The default baseline is the revision before the speed work (issue 11): the fair-comparison core
with its host-synchronising SAC update.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _worktree(rev: str) -> Path:
    sha = subprocess.check_output(["git", "-C", str(ROOT), "rev-parse", rev], text=True).strip()
    path = Path(tempfile.gettempdir()) / f"pss_baseline_{sha[:10]}"
    if not (path / "src" / "pss").exists():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "prune"], check=True)
        if path.exists():
            shutil.rmtree(path)
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(path), sha],
            check=True,
            stdout=subprocess.DEVNULL,
        )
    return path


def _command(src: Path, run_dir: Path, steps: int, seed: int) -> tuple[list[str], dict]:
    env = {**os.environ, "PYTHONPATH": str(src / "src"), "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-c",
        "import sys; from pss.cli import main; sys.exit(main(sys.argv[1:]))",
        "train",
        "diffusion-fetch-pick-place-pss",
        "--run-dir",
        str(run_dir),
        "--seed",
        str(seed),
        "--total-env-steps",
        str(steps),
        "--threads",
        "1",
        "--no-progress",
    ]
    return cmd, env


def _final(run_dir: Path) -> dict:
    rows = list(csv.DictReader(open(run_dir / "evals.csv")))
    last = rows[-1]
    return {
        "env_steps": int(last["env_steps"]),
        "success": float(last["success_rate"]),
        "lo": float(last["ci_low"]),
        "hi": float(last["ci_high"]),
        "train_wall_s": float(last["wall_s"]),
    }


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--baseline", default="503dac4~1", help="git revision of the 'before' row")
    ap.add_argument("--steps", type=int, default=30_000, help="env steps (the demo's budget)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sequential", action="store_true", help="run the two one after the other")
    ap.add_argument("--work", default=None, help="folder for the two run folders (default: temp)")
    ap.add_argument("--out", default=None, help="also write the table to this markdown file")
    args = ap.parse_args()

    base_src = _worktree(args.baseline)
    work = Path(args.work or tempfile.mkdtemp(prefix="pss_demo_speed_"))
    work.mkdir(parents=True, exist_ok=True)
    rows = [("baseline " + args.baseline, base_src), ("this checkout", ROOT)]
    procs, started, walls = [], {}, {}
    for label, src in rows:
        run_dir = work / label.split()[0]
        if run_dir.exists():
            shutil.rmtree(run_dir)  # always a fresh run, never a resumed one
        cmd, env = _command(src, run_dir, args.steps, args.seed)
        log = open(work / f"{label.split()[0]}.log", "w")
        started[label] = time.time()
        p = subprocess.Popen(cmd, env=env, cwd=src, stdout=log, stderr=subprocess.STDOUT)
        procs.append((label, run_dir, p))
        if args.sequential:
            p.wait()
            walls[label] = time.time() - started[label]
    for label, _, p in procs:
        if p.wait() != 0:
            raise SystemExit(f"{label} failed: see {work}/{label.split()[0]}.log")
        walls.setdefault(label, time.time() - started[label])
    res = {label: _final(run_dir) for label, run_dir, _ in procs}
    b, a = res[rows[0][0]], res[rows[1][0]]
    lines = [
        f"`python benchmarks/demo_speed.py --baseline {args.baseline} --steps {args.steps} "
        f"--seed {args.seed}{' --sequential' if args.sequential else ''}`: "
        f"`pss train diffusion-fetch-pick-place-pss` (the PSS phase of `make demo`), one learner "
        f"thread each, {'back to back' if args.sequential else 'both at once, one per core'}",
        "",
        "| source | PSS phase wall (process) | training wall in evals.csv | final evaluation (100 episodes) [95% CI] |",
        "|---|---|---|---|",
    ]
    for label, _, _ in procs:
        r = res[label]
        lines.append(
            f"| {label} | {walls[label] / 60:.1f} min | {r['train_wall_s'] / 60:.1f} min | "
            f"{r['success']:.2f} [{r['lo']:.2f}, {r['hi']:.2f}] at {r['env_steps']:,} steps |"
        )
    lines += [
        "",
        f"Speed-up of the PSS phase: **{walls[rows[0][0]] / walls[rows[1][0]]:.2f}x** "
        f"(training wall: {b['train_wall_s'] / a['train_wall_s']:.2f}x).",
    ]
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
