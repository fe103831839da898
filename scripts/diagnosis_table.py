"""The RoboMimic collapse diagnosis tables (docs/robomimic.md), computed from a sweep folder of
the `ablation` kind (`pss sweep can-flow-diagnosis`): per run, its curve, the frozen base, the
rise (the evaluations at 1/4 and 1/2 of the budget, pooled) against the final window (the last
two, pooled), and the learner's diagnostics at the end; then the baseline's logs over time.

One seed per factor: every comparison is episode by episode (Newcombe's hybrid score 95 %
interval of a difference of two proportions), a statement about these runs, not about seeds;
the verdicts are computed here, never written by hand. Runs still going are marked `partial`.

    python scripts/diagnosis_table.py docs/campaign/can-flow-diagnosis > docs/robomimic_diagnosis.md
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from pss.utils.figures import plot_curves  # noqa: E402
from pss.utils.stats import newcombe_difference  # noqa: E402


def _evals(run: Path) -> list[dict]:
    p = run / "evals.csv"
    if not p.exists():
        return []
    with open(p) as f:
        return [
            {
                "steps": int(r["env_steps"]),
                "n": int(r["n_episodes"]),
                "s": round(float(r["success_rate"]) * int(r["n_episodes"])),
            }
            for r in csv.DictReader(f)
        ]


def _lines(run: Path, event: str) -> list[dict]:
    p = run / "metrics.jsonl"
    if not p.exists():
        return []
    return [d for d in map(json.loads, p.read_text().splitlines()) if d.get("event") == event]


def _pool(rows: list[dict]) -> tuple[int, int]:
    return sum(r["s"] for r in rows), sum(r["n"] for r in rows)


def _cmp(a: tuple[int, int], b: tuple[int, int], up: str, down: str, same: str) -> str:
    d, lo, hi = newcombe_difference(a[0], a[1], b[0], b[1])
    word = up if lo > 0 else down if hi < 0 else same
    return f"{d:+.2f} [{lo:+.2f}, {hi:+.2f}] {word}"


def _f(x, nd: int = 2) -> str:
    return "—" if x is None else f"{x:.{nd}f}"


def main(folder: Path) -> None:
    sweep = json.loads((folder / "sweep.json").read_text())
    runs = [(r["id"], r["label"], r["overrides"]) for r in sweep["runs"]]
    first = sweep["runs"][0]["train"]
    budget = first["total_env_steps"]
    base_eval = None
    # the frozen base on each evaluation's own episodes (scripts/base_by_evaluation.py), if
    # measured: the paired reference for the final window
    base_by: dict[int, tuple[int, int]] = {}
    if (folder / "base_by_eval-s0.csv").exists():
        import csv

        with open(folder / "base_by_eval-s0.csv") as f:
            for r in csv.DictReader(f):
                n = int(r["n_episodes"])
                base_by[int(r["index"])] = (round(float(r["success_rate"]) * n), n)
    curves: dict[str, Path] = {}
    rows = []
    baseline_final = None
    for rid, label, over in runs:
        run = folder / rid
        ev = _evals(run)
        if (run / "base_eval.json").exists():
            b = json.loads((run / "base_eval.json").read_text())
            base_eval = base_eval or (b["successes"], b["episodes"])
        if not ev:
            rows.append(f"| {label} | not run yet | | | | | | | | | | |")
            continue
        curves[label] = run / "evals.csv"
        done = (run / "done.json").exists()
        rise = _pool([r for r in ev if 0 < r["steps"] <= budget // 2 + 100])
        final = _pool(ev[-2:]) if len(ev) >= 4 else None
        last_two = [len(ev) - 2, len(ev) - 1]
        same = (
            tuple(map(sum, zip(*(base_by[i] for i in last_two), strict=True)))
            if all(i in base_by for i in last_two)
            else None
        )
        ref = same or base_eval
        if label == "baseline" and final is not None and done:
            baseline_final = final
        train = _lines(run, "train")
        last = train[-1] if train else {}
        last_eval = _lines(run, "eval")[-1]
        curve = " → ".join(f"{r['s'] / r['n']:.2f}" for r in ev)
        cells = [
            label + ("" if done else " (partial)"),
            ", ".join(f"{k}={v}" for k, v in over.items() if runs[0][2].get(k) != v) or "—",
            curve,
            f"{rise[0] / rise[1]:.2f} ({rise[1]})" if rise[1] else "—",
            f"{final[0] / final[1]:.2f} ({final[1]})" if final else "—",
            _cmp(final, ref, "above base", "below base", "not distinguishable")
            if final and ref
            else "—",
            _cmp(final, rise, "rises", "falls", "holds") if final and rise[1] else "—",
            _cmp(final, baseline_final, "better", "worse", "not distinguishable")
            if final and baseline_final and label != "baseline"
            else "—",
            _f(last.get("train/alpha")),
            _f(last.get("train/entropy")),
            _f(last.get("train/mean_near_bound")),
            _f(last_eval.get("eval/q_bias_success")),
        ]
        rows.append("| " + " | ".join(cells) + " |")
    fig = folder / "curves.png"
    plot_curves(
        curves,
        fig,
        baseline=base_eval[0] / base_eval[1] if base_eval else None,
        title=f"{sweep['sweep']}: one factor at a time (seed {first['seed']})",
    )
    n_ev = first["eval_episodes"]
    print(
        f"Scale: {first['task']}, {first['family']} base, PSS k = {first['k']}, seed "
        f"{first['seed']}, {budget:,} env steps, a {n_ev}-episode evaluation every "
        f"{first['eval_every']:,} (the frozen base: {base_eval[1] if base_eval else '—'} episodes, "
        f"{base_eval[0] / base_eval[1]:.2f}). Rise: the evaluations after step 0 up to half the "
        "budget, pooled; final: the last two, pooled (episodes in brackets). Differences are "
        "Newcombe hybrid score 95 % intervals over episodes of one seed. alpha, entropy (unit "
        "box, nats) and mean@bound (the share of the actor's mean action coordinates within 5 % "
        "of the bound) are from the last train/* line; Q bias is the critic's Q minus the soft "
        "Monte-Carlo return on the last evaluation's successful episodes."
        if base_eval
        else ""
    )
    if base_by:
        n_by = next(iter(base_by.values()))[1]
        print()
        print(
            "The frozen base on each evaluation's own episodes (prior noise, "
            f"{n_by} episodes each; `scripts/base_by_evaluation.py`): "
            + " → ".join(f"{base_by[i][0] / base_by[i][1]:.2f}" for i in sorted(base_by))
            + ". Final − base compares the final window with the base on the same two "
            "evaluations' episodes (the same starts), where measured; otherwise with the "
            "base's first-evaluation episodes."
        )
    print()
    print(
        "| factor | overrides | curve | rise | final | final − base | final − rise | final − baseline "
        "| alpha | entropy | mean@bound | Q bias |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    print()
    print(f"![curves]({fig.relative_to('docs')})")
    base = folder / runs[0][0]
    train = _lines(base, "train")
    if train:
        print()
        print(f"The baseline's learner over time ({runs[0][0]}, every train/* line):")
        print()
        keys = [
            ("train/alpha", "alpha"),
            ("train/entropy", "entropy"),
            ("train/near_bound", "sample@bound"),
            ("train/mean_near_bound", "mean@bound"),
            ("train/std", "std"),
            ("train/q", "Q"),
            ("train/target_q_spread", "twin spread"),
            ("train/critic_loss", "critic loss"),
            ("train/critic_grad_norm", "critic |g|"),
            ("train/actor_grad_norm", "actor |g|"),
            ("train/episode_success", "train success"),
        ]
        print("| env steps | " + " | ".join(k for _, k in keys) + " |")
        print("|---|" + "---|" * len(keys))
        for d in train:
            if "train/alpha" in d:
                print(f"| {d['env_steps']:,} | " + " | ".join(_f(d.get(k)) for k, _ in keys) + " |")
        evs = _lines(base, "eval")
        print()
        print(
            "| eval at | success | mean-action success | Q | discounted return | Q (successes) "
            "| soft return (successes) | Q bias |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for d in evs:
            print(
                f"| {d['env_steps']:,} | {_f(d.get('eval/success_rate'))} | "
                f"{_f(d.get('eval/mean_action_success_rate'))} | {_f(d.get('eval/q'), 1)} | "
                f"{_f(d.get('eval/mc_return'), 1)} | {_f(d.get('eval/q_success'), 1)} | "
                f"{_f(d.get('eval/soft_return_success'), 1)} | {_f(d.get('eval/q_bias_success'), 1)} |"
            )


if __name__ == "__main__":
    main(Path(sys.argv[1]))
