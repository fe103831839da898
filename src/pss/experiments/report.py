"""``pss report DIR... --out REPORT_DIR``: the paper's tables and figures from run or sweep folders.

It reads only the small files a run folder keeps (``config.json``, ``evals.csv``,
``metrics.jsonl``, ``spectrum.json``; a sweep's ``sweep.json`` / ``status.json`` /
``done.json``), so a committed campaign regenerates its report without checkpoints or replay.

``report.md`` and a self-contained ``report.html`` (figures embedded) hold:

- the decoder-response spectra of every base found (E(k) against k, the k/D diagonal, k = 8);
- learning curves per (task, family) with full latent and PSS overlaid: a thin line per seed,
  the mean in bold and a 95 % band (bootstrap over seeds);
- the basis-ablation and dimension-sweep figures;
- Table II (final-window means), the stable-80 / late-std / regression claims and Table III, each
  beside the paper's number (SPEC section 6);
- multi-seed aggregates (mean and IQM over seeds with stratified-bootstrap 95 % intervals and
  the probability of improvement, from rliable);
- for every number: the runs, seeds, checkpoint hash and the command that made it.

Missing runs (listed in a sweep but absent) and partial runs (fewer evaluations than their
config schedules, or no ``done.json`` in a sweep) are marked, never dropped silently.
"""

from __future__ import annotations

import base64
import csv
import json
import math
import re
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from pss.errors import MissingExtraError, PSSError
from pss.experiments.metrics import (
    TooFewEvaluations,
    final_window_mean,
    late_variability,
    post_threshold_regressions,
    stable_step,
)
from pss.utils.common import read_json, write_json

# SPEC section 6: what the paper reports (final-five means; Table III at 4e6 steps)
PAPER_TABLE_II = {
    ("diffusion", "robomimic-lift"): (0.981, 0.981),
    ("diffusion", "robomimic-can"): (0.831, 0.884),
    ("diffusion", "robomimic-square"): (0.716, 0.878),
    ("flow", "robomimic-lift"): (0.773, 0.999),
    ("flow", "robomimic-can"): (0.302, 0.914),
    ("flow", "robomimic-square"): (0.362, 0.459),
}
PAPER_BASIS = {"top": 0.838, "random": 0.346, "least": 0.498}
PAPER_K = {2: 0.519, 4: 0.714, 8: 0.838, 16: 0.129, 28: 0.445}
PAPER_E8 = "diffusion >= 0.979 on all three tasks; flow 0.842-0.981; isotropic 8/28 = 0.286"
REPORTING_HORIZON = {("flow", "robomimic-lift"): 2_000_000}
"""Flow-Lift: the paper reports the last five evaluations at or before 2e6 steps."""


@dataclass
class ReportArgs:
    """Tables and figures of the paper's protocol from run or sweep folders (report.md, report.html)."""

    dirs: tyro.conf.Positional[tuple[Path, ...]]
    """Run folders, sweep folders, or folders holding them (searched recursively)."""
    out: Path = Path("report")
    """Output folder for report.md, report.html and the figures."""
    window: int = 5
    """Final-window length (the paper: the last five evaluations)."""
    threshold: float = 0.8
    """Success threshold of the stable step and the regressions (the paper: 0.8)."""
    reps: int = 2000
    """Bootstrap resamples for the intervals."""
    seed: int = 0


# ---------------------------------------------------------------------------------- reading
@dataclass
class Run:
    path: Path
    train: dict[str, Any]
    steps: np.ndarray
    rates: np.ndarray
    n_episodes: int
    base_rate: float | None
    checkpoint_hash: str
    command: str
    sweep: str | None = None
    kind: str | None = None
    label: str | None = None
    status: str = "done"
    expected_evals: int = 0
    spectrum: dict | None = None

    @property
    def seed(self) -> int:
        return int(self.train["seed"])

    @property
    def task(self) -> str:
        return self.train["task"]

    @property
    def family(self) -> str:
        return self.train["family"]

    @property
    def mode(self) -> str:
        return self.train["mode"]

    @property
    def condition(self) -> tuple:
        t = self.train
        pss = t["mode"] == "pss"
        return (
            t["task"],
            t["family"],
            t["mode"],
            t["k"] if pss else None,
            t["basis"] if pss else None,
        )

    @property
    def partial(self) -> bool:
        return self.status != "done" or len(self.steps) < self.expected_evals

    def name(self) -> str:
        return self.path.name


def _read_evals(path: Path) -> tuple[np.ndarray, np.ndarray, int]:
    with open(path) as f:
        rows = list(csv.DictReader(f))
    steps = np.array([int(r["env_steps"]) for r in rows], dtype=np.int64)
    rates = np.array([float(r["success_rate"]) for r in rows])
    n = int(rows[0]["n_episodes"]) if rows else 0
    return steps, rates, n


def _expected_evals(t: dict) -> int:
    from pss.experiments.cost import scheduled_evaluations

    first = 0 if t.get("eval_at_start", True) else t["eval_every"]
    return scheduled_evaluations(t["total_env_steps"], t["eval_every"], first)


def _base_rate(run_dir: Path) -> float | None:
    if (run_dir / "base_eval.json").exists():
        return float(read_json(run_dir / "base_eval.json")["success_rate"])
    if (run_dir / "metrics.jsonl").exists():
        for line in open(run_dir / "metrics.jsonl"):
            if '"eval/base_success_rate"' in line:
                return float(json.loads(line)["eval/base_success_rate"])
    return None


def _shown(path: Path) -> str:
    """A path as the user would type it: relative to the working folder when inside it."""
    import os

    rel = os.path.relpath(path)
    return rel if not rel.startswith("..") else str(path)


def _sweep_command(sweep_dir: Path, defn: dict) -> str:
    seeds = " ".join(str(s) for s in defn["seeds"])
    return f"pss sweep {defn['sweep']} --seeds {seeds} --out {_shown(sweep_dir)}"


def load_runs(dirs: tuple[Path, ...]) -> tuple[list[Run], list[dict]]:
    """Every run under ``dirs`` and the runs sweeps list but nobody ran (``missing``)."""
    runs: list[Run] = []
    missing: list[dict] = []
    seen: set[Path] = set()
    for d in dirs:
        d = Path(d)
        if not d.exists():
            raise PSSError(f"report folder '{d}' does not exist")
        cands = [d] if (d / "config.json").exists() else []
        cands += sorted(p.parent for p in d.rglob("config.json") if p.parent != d)
        for rd in cands:
            rd = rd.resolve()
            if rd in seen or not (rd / "evals.csv").exists():
                continue
            try:
                rec = read_json(rd / "config.json")
            except (OSError, json.JSONDecodeError):
                continue
            if "train" not in rec:
                continue  # a pretraining folder, not an RL run
            seen.add(rd)
            steps, rates, n = _read_evals(rd / "evals.csv")
            run = Run(
                rd,
                rec["train"],
                steps,
                rates,
                n,
                _base_rate(rd),
                rec.get("checkpoint_hash") or "",
                rec.get("command")
                or f"pss train {rec['train'].get('name', '?')} --seed {rec['train']['seed']}",
                expected_evals=_expected_evals(rec["train"]),
                spectrum=read_json(rd / "spectrum.json")
                if (rd / "spectrum.json").exists()
                else None,
            )
            sw = rd.parent / "sweep.json"
            if sw.exists():
                defn = read_json(sw)
                entry = next((r for r in defn["runs"] if r["id"] == rd.name), None)
                run.sweep, run.kind = defn["sweep"], defn["kind"]
                run.label = entry["label"] if entry else None
                run.command = _sweep_command(rd.parent, defn)
                run.status = "done" if (rd / "done.json").exists() else "partial"
            runs.append(run)
        for sw in sorted(
            set(d.rglob("sweep.json"))
            | ({d / "sweep.json"} if (d / "sweep.json").exists() else set())
        ):
            defn = read_json(sw)
            for r in defn["runs"]:
                if not (sw.parent / r["id"] / "evals.csv").exists():
                    missing.append(
                        {"sweep": defn["sweep"], "run": r["id"], "folder": str(sw.parent)}
                    )
    if not runs:
        raise PSSError(
            f"no training runs under {', '.join(map(str, dirs))}: expected run folders with "
            "config.json and evals.csv (pss train, pss sweep)"
        )
    return dedupe(runs), missing


def _reused(run: Run) -> bool:
    st = run.path.parent / "status.json"
    if not st.exists():
        return False
    try:
        return bool(read_json(st).get(run.path.name, {}).get("reused_from"))
    except (OSError, json.JSONDecodeError):
        return False


def dedupe(runs: list[Run]) -> list[Run]:
    """One run per (condition, seed, checkpoint, budget): a sweep that reused a sibling's
    finished run holds a copy of it, which must not count as a second seed."""
    keep: dict[tuple, Run] = {}
    for r in sorted(runs, key=_reused):  # originals first
        key = (
            r.condition,
            r.seed,
            r.checkpoint_hash,
            r.train["total_env_steps"],
            r.train["eval_every"],
        )
        keep.setdefault(key, r)
    return [
        r
        for r in runs
        if keep.get(
            (
                r.condition,
                r.seed,
                r.checkpoint_hash,
                r.train["total_env_steps"],
                r.train["eval_every"],
            )
        )
        is r
    ]


# ---------------------------------------------------------------------------------- numbers
@dataclass
class CurveMetrics:
    final: float | None
    final_note: str
    stable: int | None
    late_std: float
    regressions: int


def curve_metrics(run: Run, window: int, threshold: float) -> CurveMetrics:
    horizon = (
        REPORTING_HORIZON.get((run.family, run.task))
        if run.train["total_env_steps"] > 2_000_000
        else None
    )
    try:
        final = (
            final_window_mean(run.rates, window, run.steps, horizon)
            if horizon
            else final_window_mean(run.rates, window)
        )
        note = ""
    except TooFewEvaluations as e:
        final, note = None, str(e)
    return CurveMetrics(
        final,
        note,
        stable_step(run.steps, run.rates, threshold),
        late_variability(run.rates),
        post_threshold_regressions(run.rates, threshold),
    )


def _rliable():
    try:
        from rliable import library as rly
        from rliable import metrics as rm
    except ImportError as e:
        raise MissingExtraError("rliable", "report", "pss report's bootstrap intervals") from e
    return rly, rm


def aggregate(groups: dict[str, list[float]], reps: int, seed: int) -> dict[str, dict[str, float]]:
    """Mean and IQM over seeds with 95 % stratified-bootstrap intervals (rliable)."""
    rly, rm = _rliable()
    scores = {k: np.asarray(v, dtype=float).reshape(-1, 1) for k, v in groups.items() if len(v)}
    if not scores:
        return {}
    np.random.seed(seed)  # rliable draws from numpy's global stream
    agg = lambda x: np.array([rm.aggregate_mean(x), rm.aggregate_iqm(x)])  # noqa: E731
    point, ci = rly.get_interval_estimates(scores, agg, reps=reps)
    return {
        k: {
            "n": len(groups[k]),
            "mean": float(point[k][0]),
            "mean_lo": float(ci[k][0, 0]),
            "mean_hi": float(ci[k][1, 0]),
            "iqm": float(point[k][1]),
            "iqm_lo": float(ci[k][0, 1]),
            "iqm_hi": float(ci[k][1, 1]),
        }
        for k in scores
    }


def probability_of_improvement(
    x: list[float], y: list[float], reps: int, seed: int
) -> tuple[float, float, float]:
    """P(X > Y) over seeds with a 95 % bootstrap interval (rliable), X and Y final-window means."""
    rly, rm = _rliable()
    np.random.seed(seed)
    pair = {"x,y": (np.asarray(x, float).reshape(-1, 1), np.asarray(y, float).reshape(-1, 1))}
    point, ci = rly.get_interval_estimates(pair, rm.probability_of_improvement, reps=reps)
    return float(point["x,y"]), float(ci["x,y"][0]), float(ci["x,y"][1])


def _band(
    curves: list[np.ndarray], reps: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds and a 95 % percentile-bootstrap band, per evaluation."""
    m = np.stack(curves)  # [seeds, evals]
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(m), size=(reps, len(m)))
    boots = m[idx].mean(1)  # [reps, evals]
    return m.mean(0), np.percentile(boots, 2.5, axis=0), np.percentile(boots, 97.5, axis=0)


# ---------------------------------------------------------------------------------- figures
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


COLORS = {"pss": "#0072B2", "full": "#D55E00"}
PALETTE = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000", "#999999"]


def fig_spectra(spectra: list[dict], path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.4, 3.6), dpi=120)
    dmax = 1
    for i, s in enumerate(spectra):
        e = np.asarray(s["energy"])
        d = len(e)
        dmax = max(dmax, d)
        ls = "-" if s.get("family") == "diffusion" else "--"
        ax.plot(
            np.arange(1, d + 1),
            e,
            ls,
            marker="o",
            ms=2.5,
            color=PALETTE[i % len(PALETTE)],
            label=f"{s.get('task', '?')} {s.get('family', '?')} (D={d}, E(8)={e[min(7, d - 1)]:.3f})",
        )
        ax.plot([0, d], [0, 1], ":", color="gray", lw=0.8)
    ax.axvline(8, color="gray", lw=0.8)
    ax.text(8.2, 0.05, "k = 8", fontsize=7, color="gray")
    ax.set_xlabel("k (controlled directions)")
    ax.set_ylabel("E(k), cumulative response energy")
    ax.set_ylim(0, 1.02)
    ax.set_xlim(0.5, dmax + 0.5)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, loc="lower right")
    ax.set_title("decoder-response spectra (dotted: isotropic k/D)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def fig_curves(groups: dict[str, list[Run]], path: Path, title: str, reps: int, seed: int) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.4, 3.6), dpi=120)
    base = [r.base_rate for rs in groups.values() for r in rs if r.base_rate is not None]
    for i, (label, rs) in enumerate(groups.items()):
        c = (
            COLORS.get(rs[0].mode, PALETTE[i % len(PALETTE)])
            if len(groups) <= 2
            else PALETTE[i % len(PALETTE)]
        )
        n = min(len(r.steps) for r in rs)
        for r in rs:
            ax.plot(r.steps, r.rates, "-", lw=0.6, alpha=0.45, color=c)
        if n:
            mean, lo, hi = _band([r.rates[:n] for r in rs], reps, seed)
            x = rs[0].steps[:n]
            ax.plot(x, mean, "-", lw=2.2, color=c, label=f"{label} (n={len(rs)})")
            ax.fill_between(x, lo, hi, color=c, alpha=0.18)
    if base:
        ax.axhline(
            float(np.mean(base)),
            color="gray",
            ls="--",
            lw=1,
            label=f"frozen base {np.mean(base):.2f}",
        )
    ax.set_xlabel("environment steps")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def fig_bars(
    labels: list[str],
    agg: dict[str, dict],
    paper: dict[str, float] | None,
    path: Path,
    title: str,
    xlabel: str,
) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.0, 3.4), dpi=120)
    x = np.arange(len(labels))
    means = [agg[k]["mean"] if k in agg else np.nan for k in labels]
    err = [
        [agg[k]["mean"] - agg[k]["mean_lo"] if k in agg else 0 for k in labels],
        [agg[k]["mean_hi"] - agg[k]["mean"] if k in agg else 0 for k in labels],
    ]
    ax.bar(
        x - 0.18,
        means,
        0.36,
        yerr=err,
        capsize=3,
        color="#0072B2",
        label="this report (mean, 95% CI)",
    )
    if paper:
        ax.bar(
            x + 0.18,
            [paper.get(k, np.nan) for k in labels],
            0.36,
            color="#BBBBBB",
            label="paper (Diffusion-Square)",
        )
    ax.set_xticks(x, labels)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("final-window success")
    ax.set_ylim(0, 1.05)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# ---------------------------------------------------------------------------------- assembly
def _fmt(x: float | None, nd: int = 3) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"


def _ci(a: dict, key: str = "mean") -> str:
    return f"{a[key]:.3f} [{a[key + '_lo']:.3f}, {a[key + '_hi']:.3f}]"


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", s).strip("-").lower()


@dataclass
class Report:
    md: list[str] = field(default_factory=list)
    figures: list[str] = field(default_factory=list)
    data: dict[str, Any] = field(default_factory=dict)


def _provenance(rs: list[Run]) -> str:
    seeds = sorted({r.seed for r in rs})
    hashes = sorted({r.checkpoint_hash for r in rs})
    cmds = sorted({r.command for r in rs})
    return (
        f"runs {', '.join(r.name() for r in rs)}; seeds {seeds}; checkpoint {', '.join(hashes)}; "
        f"command `{'`, `'.join(cmds)}`"
    )


def build_report(args: ReportArgs) -> Path:
    runs, missing = load_runs(tuple(args.dirs))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rep = Report()
    md = rep.md
    metrics = {r.path: curve_metrics(r, args.window, args.threshold) for r in runs}
    md.append("# PSS report")
    md.append("")
    md.append(
        f"Generated by `pss report {' '.join(str(d) for d in args.dirs)} --out {out}` from {len(runs)} run(s). "
        f"Final-window mean: the last {args.window} evaluations (Flow-Lift: at or before 2e6 steps); "
        f"stable-{int(args.threshold * 100)}: the env step of the third of the first three consecutive evaluations "
        f">= {args.threshold}; late std: population std of the final 20 % of evaluations; regressions: "
        f"evaluations below {args.threshold} after the first one at or above it (SPEC section 5). Intervals are "
        f"95 % bootstrap intervals over seeds ({args.reps} resamples; rliable)."
    )
    md.append("")
    partial = [r for r in runs if r.partial]
    if partial or missing:
        md.append("## Missing and partial runs")
        md.append("")
        md.append("| run | state | evaluations | folder |")
        md.append("|---|---|---|---|")
        for r in partial:
            md.append(
                f"| {r.name()} | partial ({r.status}) | {len(r.steps)} of {r.expected_evals} | `{r.path}` |"
            )
        for m in missing:
            md.append(
                f"| {m['run']} | missing (sweep {m['sweep']}) | 0 | `{_shown(Path(m['folder']))}` |"
            )
        md.append("")
        md.append(
            "Partial runs are included in the tables below with their evaluations so far and marked `*`."
        )
        md.append("")

    # spectra -----------------------------------------------------------------------------
    spectra = {}
    for r in runs:
        if r.spectrum and r.spectrum.get("checkpoint_hash"):
            spectra.setdefault(r.spectrum["checkpoint_hash"], r.spectrum)
    if spectra:
        f = "spectra.png"
        fig_spectra(list(spectra.values()), out / f)
        md.append("## Decoder-response spectra")
        md.append("")
        md.append(f"![spectra]({f})")
        md.append("")
        md.append("| base | D | E(2) | E(4) | E(8) | isotropic 8/D | N | checkpoint |")
        md.append("|---|---|---|---|---|---|---|---|")
        for h, s in spectra.items():
            e = s["energy"]
            d = len(e)
            md.append(
                f"| {s.get('task')} {s.get('family')} | {d} | {e[min(1, d - 1)]:.3f} | {e[min(3, d - 1)]:.3f} | "
                f"{e[min(7, d - 1)]:.3f} | {min(8, d) / d:.3f} | {s.get('N')} | {h} |"
            )
        md.append("")
        md.append(f"Paper: E(8) {PAPER_E8}.")
        md.append("")
        rep.figures.append(f)

    # learning curves and Table II -----------------------------------------------------------
    by_cond: dict[tuple, list[Run]] = defaultdict(list)
    for r in runs:
        by_cond[r.condition].append(r)
    pairs: dict[tuple[str, str], dict[str, list[Run]]] = defaultdict(dict)
    for cond, rs in by_cond.items():
        task, fam, mode, k, basis = cond
        if mode == "full":
            pairs[(task, fam)]["full latent"] = rs
        elif basis == "top" and k == 8:
            pairs[(task, fam)][f"PSS k={k}"] = rs
    md.append("## Learning curves and Table II (full latent vs PSS)")
    md.append("")
    table = [
        "| generator | task | full latent | PSS | paper full | paper PSS | seeds | base |",
        "|---|---|---|---|---|---|---|---|",
    ]
    claims = [
        "| generator | task | condition | stable-80 step (per seed) | late std (mean) | regressions (sum) | PSS reaches stable-80 earlier |",
        "|---|---|---|---|---|---|---|",
    ]
    aggs_all: dict[str, dict] = {}
    prov: list[str] = []
    for (task, fam), groups in sorted(pairs.items()):
        f = f"curves_{_slug(task)}_{_slug(fam)}.png"
        fig_curves(groups, out / f, f"{fam} on {task}", args.reps, args.seed)
        rep.figures.append(f)
        md.append(f"![{task} {fam}]({f})")
        md.append("")
        finals = {
            lab: [metrics[r.path].final for r in rs if metrics[r.path].final is not None]
            for lab, rs in groups.items()
        }
        agg = aggregate(finals, args.reps, args.seed)
        aggs_all.update({f"{fam} {task} {lab}": a for lab, a in agg.items()})
        paper = PAPER_TABLE_II.get((fam, task))
        cell = {
            lab: (_ci(agg[lab]) + ("*" if any(r.partial for r in groups[lab]) else ""))
            if lab in agg
            else "n/a"
            for lab in groups
        }
        base = [r.base_rate for rs in groups.values() for r in rs if r.base_rate is not None]
        pss_lab = next((lab for lab in groups if lab.startswith("PSS")), None)
        seeds = sorted({r.seed for rs in groups.values() for r in rs})
        table.append(
            f"| {fam} | {task} | {cell.get('full latent', '—')} | {cell.get(pss_lab, '—') if pss_lab else '—'} | "
            f"{_fmt(paper[0]) if paper else '— (no paper run)'} | {_fmt(paper[1]) if paper else '—'} | {seeds} | "
            f"{_fmt(float(np.mean(base))) if base else '—'} |"
        )
        stable_by = {}
        for lab, rs in groups.items():
            st = [metrics[r.path].stable for r in rs]
            stable_by[lab] = st
            claims.append(
                f"| {fam} | {task} | {lab} | {', '.join('never' if s is None else f'{s:,}' for s in st)} | "
                f"{np.mean([metrics[r.path].late_std for r in rs]):.3f} | {sum(metrics[r.path].regressions for r in rs)} | "
                + (_earlier(stable_by, pss_lab) if lab == pss_lab else "")
                + " |"
            )
        if "full latent" in finals and pss_lab and finals["full latent"] and finals[pss_lab]:
            p, lo, hi = probability_of_improvement(
                finals[pss_lab], finals["full latent"], args.reps, args.seed
            )
            md.append(
                f"P(PSS > full latent) over seeds, final-window means: {p:.2f} [{lo:.2f}, {hi:.2f}] (rliable)."
            )
            md.append("")
            rep.data[f"poi {fam} {task}"] = (p, lo, hi)
        for lab, rs in groups.items():
            prov.append(f"- {fam} {task} {lab}: {_provenance(rs)}")
    md.append(
        "Table II layout: final-window mean over seeds, 95 % bootstrap interval (`*`: includes partial runs)."
    )
    md.append("")
    md += table
    md.append("")
    md.append("Claims (stable-80, late-training variability, post-threshold regressions):")
    md.append("")
    md += claims
    md.append("")

    # ablations -----------------------------------------------------------------------------
    for kind, title, key, paper_map in (
        ("basis", "Basis ablation at k = 8 (Table III)", "basis", PAPER_BASIS),
        ("k", "Dimension sweep (Table III)", "k", PAPER_K),
    ):
        groups: dict[tuple[str, str], dict[str, list[Run]]] = defaultdict(lambda: defaultdict(list))
        for r in runs:
            if r.mode != "pss" or (r.kind not in (None, kind, "main")):
                continue
            t = r.train
            if kind == "basis" and t["k"] == 8:
                groups[(r.task, r.family)][t["basis"]].append(r)
            elif kind == "k" and t["basis"] == "top":
                groups[(r.task, r.family)][str(t["k"])].append(r)
        for (task, fam), g in sorted(groups.items()):
            if len(g) < 2:
                continue  # one condition is not an ablation
            labels = sorted(
                g, key=lambda s: int(s) if s.isdigit() else ["top", "random", "least"].index(s)
            )
            finals = {
                lab: [metrics[r.path].final for r in g[lab] if metrics[r.path].final is not None]
                for lab in labels
            }
            agg = aggregate(finals, args.reps, args.seed)
            pm = {str(k): v for k, v in paper_map.items()}
            f = f"{kind}_{_slug(task)}_{_slug(fam)}.png"
            fig_bars(
                labels,
                agg,
                pm,
                out / f,
                f"{title}: {fam} on {task}",
                "basis" if kind == "basis" else "k",
            )
            rep.figures.append(f)
            md.append(f"## {title}: {fam} on {task}")
            md.append("")
            md.append(f"![{kind}]({f})")
            md.append("")
            md.append(
                f"| {key} | final-window mean [95% CI] | IQM [95% CI] | seeds | stable-80 (per seed) | paper (Diffusion-Square, 4e6 steps) |"
            )
            md.append("|---|---|---|---|---|---|")
            for lab in labels:
                a = agg.get(lab)
                st = ", ".join(
                    "never" if metrics[r.path].stable is None else f"{metrics[r.path].stable:,}"
                    for r in g[lab]
                )
                star = "*" if any(r.partial for r in g[lab]) else ""
                md.append(
                    f"| {lab} | {(_ci(a) + star) if a else 'n/a'} | {_ci(a, 'iqm') if a else 'n/a'} | "
                    f"{sorted(r.seed for r in g[lab])} | {st} | {_fmt(pm.get(lab))} |"
                )
                prov.append(f"- {kind} {fam} {task} {lab}: {_provenance(g[lab])}")
                aggs_all[f"{kind} {fam} {task} {lab}"] = a or {}
            md.append("")
            fig_curves(
                {f"{key}={lab}" if kind == "k" else lab: g[lab] for lab in labels},
                out / f"curves_{f}",
                f"{title}: {fam} on {task}",
                args.reps,
                args.seed,
            )
            rep.figures.append(f"curves_{f}")
            md.append(f"![{kind} curves](curves_{f})")
            md.append("")

    # per-run table ------------------------------------------------------------------------
    md.append("## Every run")
    md.append("")
    md.append(
        "| run | task | family | mode | k | basis | seed | evaluations | final-window | stable-80 | late std | regressions | last | base |"
    )
    md.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in sorted(
        runs,
        key=lambda r: (
            r.task,
            r.family,
            r.mode,
            r.train["k"],
            r.train["basis"],
            r.seed,
            str(r.path),
        ),
    ):
        m = metrics[r.path]
        md.append(
            f"| {r.name()}{'*' if r.partial else ''} | {r.task} | {r.family} | {r.mode} | {r.train['k'] if r.mode == 'pss' else '—'} | "
            f"{r.train['basis'] if r.mode == 'pss' else '—'} | {r.seed} | {len(r.steps)}/{r.expected_evals} | "
            f"{_fmt(m.final) if m.final is not None else 'n/a: ' + m.final_note} | {'never' if m.stable is None else f'{m.stable:,}'} | "
            f"{m.late_std:.3f} | {m.regressions} | {_fmt(float(r.rates[-1])) if len(r.rates) else '—'} | {_fmt(r.base_rate)} |"
        )
    if len(runs) == 1:
        r = runs[0]
        f = "curve.png"
        fig_curves({r.mode: [r]}, out / f, r.name(), args.reps, args.seed)
        rep.figures.append(f)
        md.append("")
        md.append(f"![curve]({f})")
    md.append("")
    md.append("## Where every number comes from")
    md.append("")
    md += sorted(set(prov)) or [f"- {r.name()}: {_provenance([r])}" for r in runs]
    md.append("")
    (out / "report.md").write_text("\n".join(md) + "\n")
    write_json(
        out / "aggregates.json", {"aggregates": aggs_all, "probability_of_improvement": rep.data}
    )
    (out / "report.html").write_text(_html("\n".join(md), out))
    return out


def _earlier(stable_by: dict[str, list], pss_lab: str | None) -> str:
    if pss_lab is None or "full latent" not in stable_by:
        return ""
    a, b = stable_by[pss_lab], stable_by["full latent"]
    inf = float("inf")
    wins = sum(
        1
        for x, y in zip(a, b, strict=False)
        if (x if x is not None else inf) < (y if y is not None else inf)
    )
    return f"{wins} of {min(len(a), len(b))} seeds"


def _html(md_text: str, out: Path) -> str:
    """A self-contained page: markdown tables and paragraphs to HTML, figures inlined."""
    import html

    lines = md_text.splitlines()
    body: list[str] = []
    i = 0
    while i < len(lines):
        ln = lines[i]
        if ln.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append([c.strip() for c in lines[i].strip("|").split("|")])
                i += 1
            head, rest = rows[0], [r for r in rows[2:]]
            body.append("<table><tr>" + "".join(f"<th>{_inline(c)}</th>" for c in head) + "</tr>")
            body += ["<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in rest]
            body.append("</table>")
            continue
        m = re.match(r"!\[(.*?)\]\((.*?)\)", ln)
        if m:
            data = base64.b64encode((out / m.group(2)).read_bytes()).decode()
            body.append(
                f'<p><img alt="{html.escape(m.group(1))}" src="data:image/png;base64,{data}"></p>'
            )
        elif ln.startswith("#"):
            level = len(ln) - len(ln.lstrip("#"))
            body.append(f"<h{level}>{_inline(ln.lstrip('#').strip())}</h{level}>")
        elif ln.strip():
            body.append(f"<p>{_inline(ln)}</p>")
        i += 1
    style = (
        "body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;line-height:1.4}"
        "table{border-collapse:collapse;margin:1em 0;font-size:13px}"
        "td,th{border:1px solid #ccc;padding:3px 7px;text-align:left}th{background:#f2f2f2}"
        "img{max-width:640px}code{background:#f5f5f5;padding:0 3px}"
    )
    return f"<!doctype html><html><head><meta charset='utf-8'><title>PSS report</title><style>{style}</style></head><body>{''.join(body)}</body></html>\n"


def _inline(s: str) -> str:
    import html

    s = html.escape(s)
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    return re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", s)
