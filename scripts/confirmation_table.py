"""The confirmation of the Can fix (docs/robomimic.md), on Can and on Lift: per run, its curve, its final window (the
last three evaluations pooled), the frozen base on the same starts where it was measured
(``scripts/base_by_evaluation.py RUN --last 3`` writes ``base_by_eval-s<seed>.csv``), else on the
first evaluation's starts (``base_eval.json``); then over seeds, PSS − base, full − base and
PSS − full with the paired-by-seed t interval, the exact sign-flip p and Holm's adjustment
within those of the sweep's three rows that have enough seeds to test; the verdict reads the
Holm-adjusted paired p, and a row whose sign-flip p disagrees with it is marked. Verdicts are
computed here from the data.

    python scripts/confirmation_table.py docs/campaign/can-flow-confirm [docs/campaign/can-confirm ...]
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

WINDOW = 3


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path) as f:
        return list(csv.DictReader(f))


def run_summary(run: Path) -> dict | None:
    """A finished run's curve, final window and base; None while it runs."""
    if not (run / "done.json").exists():
        return None
    cfg = json.loads((run / "config.json").read_text())["train"]
    evals = _rows(run / "evals.csv")
    last = evals[-WINDOW:]
    s = sum(round(float(r["success_rate"]) * int(r["n_episodes"])) for r in last)
    n = sum(int(r["n_episodes"]) for r in last)
    seed = int(cfg["seed"])
    by = run.parent / f"base_by_eval-s{seed}.csv"
    base = None
    if len(evals) >= WINDOW:
        # keyed as the report keys it: the window's index, env steps and episode count
        from pss.experiments.report.runs import base_counts_on

        wanted = [(i, int(evals[i]["env_steps"]), int(evals[i]["n_episodes"]))
                  for i in range(len(evals) - WINDOW, len(evals))]  # fmt: skip
        counts = base_counts_on(by, wanted)
        if counts is not None:
            base = (*counts, "the final window's starts")
    if base is None and (run / "base_eval.json").exists():
        b = json.loads((run / "base_eval.json").read_text())
        base = (int(b["successes"]), int(b["episodes"]), "the first evaluation's starts")
    return {
        "eval_every": int(cfg["eval_every"]),
        "task": str(cfg["task"]),
        "eval_episodes": int(cfg["eval_episodes"]),
        "run": run.name,
        "mode": cfg["mode"],
        "family": cfg["family"],
        "seed": seed,
        "steps": int(cfg["total_env_steps"]),
        "curve": [float(r["success_rate"]) for r in evals],
        "final": (s, n),
        "base": base,
    }


def table(folders: list[Path]) -> str:
    from pss.experiments.report.stats import holm, paired_test, verdict_from_p
    from pss.utils.stats import newcombe_difference

    out = []
    for folder in folders:
        if not folder.is_dir():
            out += [f"## {folder.name}", "", "Not started.", ""]
            continue
        runs = [r for r in (run_summary(p) for p in sorted(folder.iterdir()) if p.is_dir()) if r]
        if not runs:
            out += [f"## {folder.name}", "", "No finished run yet.", ""]
            continue
        r0 = runs[0]
        fam, eps, task = r0["family"], r0["eval_episodes"], r0["task"]
        out += [
            f"## {folder.name}: {fam} {task.split('-', 1)[-1].capitalize()}, the fixed `-cpu` presets",
            "",
            f"Scale: {task}, {fam} base, {r0['steps']:,} env steps a run, {eps}-episode "
            f"evaluations every {r0['eval_every']:,} env steps ({len(r0['curve'])} points); final "
            f"window = the last {WINDOW} evaluations pooled ({WINDOW * eps} episodes). Per-run "
            "intervals are Newcombe 95 % over episodes (one seed); the rows below them test over "
            "seeds.",
            "",
            f"| run | seed | curve (0 → {r0['steps'] // 1000}k) | final window | base (starts) | "
            "final − base (Newcombe) |",
            "|---|---|---|---|---|---|",
        ]
        for r in sorted(runs, key=lambda r: (r["mode"], r["seed"])):
            s, n = r["final"]
            curve = " → ".join(f"{c:.2f}" for c in r["curve"])
            if r["base"]:
                bs, bn, where = r["base"]
                d, lo, hi = newcombe_difference(s, n, bs, bn)
                base = f"{bs / bn:.3f} ({bn}, {where})"
                diff = f"{d:+.3f} [{lo:+.3f}, {hi:+.3f}]"
            else:
                base, diff = "—", "—"
            out.append(
                f"| {r['run']} | {r['seed']} | {curve} | {s / n:.3f} ({n}) | {base} | {diff} |"
            )
        final = {m: {r["seed"]: r["final"][0] / r["final"][1] for r in runs if r["mode"] == m}
                 for m in ("pss", "full")}  # fmt: skip
        # one base per seed (the starts are the seed's): the final window's where measured
        base, fallback = {}, set()
        for r in sorted(
            runs, key=lambda r: r["base"] is not None and r["base"][2].startswith("the final")
        ):
            if r["base"]:
                base[r["seed"]] = r["base"][0] / r["base"][1]
                if not r["base"][2].startswith("the final"):
                    fallback.add(r["seed"])
                else:
                    fallback.discard(r["seed"])
        tests = [
            paired_test(final["pss"], base, ("PSS", "frozen base")),
            paired_test(final["full"], base, ("full latent", "frozen base")),
            paired_test(final["pss"], final["full"], ("PSS", "full latent")),
        ]
        ps = [t.p_paired for t in tests]
        finite = [p for p in ps if p == p]
        adj = iter(holm(finite)) if finite else iter(())
        out += [
            "",
            "Over seeds (the seeds both sides ran; Holm within these three rows):",
            "",
            "| claim | n | mean difference [paired t 95 %] | paired p (Holm) | sign-flip p | verdict |",
            "|---|---|---|---|---|---|",
        ]
        for t, p in zip(tests, ps, strict=True):
            if t.verdict == "too few seeds":
                out.append(f"| {t.a} > {t.b} | {t.n} | — | — | — | too few seeds |")
                continue
            a = next(adj) if p == p else float("nan")
            v = verdict_from_p(a, t.diff, t.n)
            flip = "—" if t.p_sign_flip is None else f"{t.p_sign_flip:.3g}"
            if t.p_sign_flip is not None and (t.p_sign_flip < 0.05) != (v != "not distinguishable"):
                flip += " (disagrees)"
            out.append(
                f"| {t.a} > {t.b} | {t.n} | {t.diff:+.3f} [{t.lo:+.3f}, {t.hi:+.3f}] | "
                f"{p:.3g} ({a:.3g}) | {flip} | {v} (Holm) |"
            )
        if fallback:
            out += ["", f"The base of seed(s) {sorted(fallback)} is its first evaluation's "
                    f"{eps} episodes: measure the final window's with base_by_evaluation.py --last 3."]  # fmt: skip
        out.append("")
    return "\n".join(out)


if __name__ == "__main__":
    print(table([Path(p) for p in sys.argv[1:]]))
