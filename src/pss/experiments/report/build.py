"""``pss report DIR... --out REPORT_DIR``: assembling ``report.md``, a self-contained
``report.html``, ``claims.md`` / ``claims.json`` (the paper's claims, each with its scale, its
interval method and n, a paired test and a computed verdict) and ``aggregates.json`` from the
runs, the statistics and the figures (docs/protocol.md)."""

from __future__ import annotations

import base64
import math
import re
from collections import defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from pss.errors import PSSError
from pss.experiments.report.figures import fig_bars, fig_curves, fig_spectra
from pss.experiments.report.paper import (
    PAPER_BASIS,
    PAPER_E8,
    PAPER_K,
    PAPER_TABLE_II,
    PAPER_TABLE_III_D,
)
from pss.experiments.report.runs import (
    CurveMetrics,
    Run,
    _shown,
    curve_metrics,
    final_window_base,
    load_runs,
)
from pss.experiments.report.stats import (
    ALPHA,
    IQM_MIN,
    SIGN_FLIP_MAX_N,
    T_BELOW,
    Interval,
    PairedTest,
    holm,
    iqm,
    mean_interval,
    paired_test,
    probability_of_improvement,
    sign_test,
    verdict_from_p,
)
from pss.utils.common import write_json
from pss.utils.fields import ranged
from pss.utils.paths import check_output_dir
from pss.utils.stats import binomial_noise, late_window


@dataclass
class ReportArgs:
    """Tables and figures of the paper's protocol from run or sweep folders (report.md, report.html)."""

    dirs: tyro.conf.Positional[tuple[Path, ...]]
    """Run folders, sweep folders, or folders holding them (searched recursively)."""
    out: Path = Path("report")
    """Output folder for report.md, report.html, claims.md and the figures."""
    window: ranged(int, ge=1) = 5
    """Final-window length (the paper: the last five evaluations)."""
    threshold: ranged(float, gt=0, le=1) = 0.8
    """Success threshold of the stable step and the regressions (the paper: 0.8)."""
    reps: ranged(int, ge=100) = 2000
    """Bootstrap resamples (the stratified bootstrap from 10 runs on; the probability of improvement)."""
    seed: int = 0
    progress: bool = True
    """A progress bar over the report's stages on stderr (--no-progress for logs)."""


def _fmt(x: float | None, nd: int = 3) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", s).strip("-").lower()


@dataclass
class Claim:
    """One of the paper's claims, measured here."""

    claim: str
    paper: str
    scale: str
    result: str
    test: str
    verdict: str
    family: str = ""
    """The sweep(s) whose runs the claim tests: the family its p-value is Holm-adjusted in."""
    p: float | None = None
    """The raw paired-t p-value the verdict reads (None: a claim with no paired t test)."""
    p_holm: float | None = None
    """``p`` Holm-adjusted within ``family``; the verdict reads this one."""
    p_sign_flip: float | None = None
    """The exact sign-flip permutation p beside the t test (n <= 5 pairs)."""
    effect: float = 0.0
    """The tested difference's mean (its sign decides confirmed / contradicted)."""
    n: int = 0
    """Pairs behind ``p``."""
    verdict_note: str = ""
    """What the verdict adds after the adjusted one (a second late window's verdict)."""
    sign_flip_disagrees: bool = False
    """The sign-flip p and the adjusted t verdict disagree about significance at 0.05."""

    @classmethod
    def tested(cls, claim: str, paper: str, scale: str, result: str, t: PairedTest, family: str):
        """A claim decided by one paired t test (its verdict recomputed by :func:`adjust`)."""
        return cls(
            claim,
            paper,
            scale,
            result,
            t.text(),
            t.verdict,
            family,
            None if t.verdict == "too few seeds" else t.p_paired,
            None,
            t.p_sign_flip,
            t.diff,
            t.n,
        )


def adjust(claims: list[Claim]) -> None:
    """Holm-adjust the paired-t p-values within each family and recompute those claims'
    verdicts from the adjusted p; mark where the sign-flip check disagrees."""
    families: dict[str, list[Claim]] = defaultdict(list)
    for c in claims:
        if c.p is not None:
            families[c.family].append(c)
    for members in families.values():
        for c, q in zip(members, holm([c.p for c in members]), strict=True):  # type: ignore[misc]
            c.p_holm = q
            v = verdict_from_p(q, c.effect, c.n)
            same = c.verdict_note.endswith(f": {v}")  # the other window agrees: said once
            c.verdict = f"{v} ({c.verdict_note})" if c.verdict_note and not same else v
            if c.p_sign_flip is not None:
                c.sign_flip_disagrees = (c.p_sign_flip < ALPHA) != (q < ALPHA)


WALL_TIE = 0.05
"""Wall times a run within this fraction of each other name no cheaper encoder: the machine's
load moves a run's wall time by more than that."""

ENCODER_ORDER = ["base features", "pixels"]
"""How the SAC-encoder section orders :attr:`Run.sac_sees` (the cheaper, shipped default first)."""

ADAPT_ORDER = ["global", "reprobe", "cluster", "local"]
"""How the adaptive section orders ``TrainConfig.adapt``'s values (the global basis first)."""


def _adaptive(r: Run) -> bool:
    """A run of the adaptive-basis comparison: a ``kind = "adaptive"`` sweep's, or any run
    whose basis adapts (``adapt`` other than global)."""
    return r.kind == "adaptive" or r.train.get("adapt", "global") != "global"


def _base_mean(rs: list[Run]) -> float | None:
    """The frozen base's mean success over the runs' own base evaluations (None without any)."""
    b = [r.base_rate for r in rs if r.base_rate is not None]
    return float(np.mean(b)) if b else None


def _family(rs: list[Run]) -> str:
    return " + ".join(sorted({r.sweep or "(no sweep)" for r in rs}))


@dataclass
class Report:
    md: list[str] = field(default_factory=list)
    figures: list[str] = field(default_factory=list)
    claims: list[Claim] = field(default_factory=list)
    aggregates: dict[str, Any] = field(default_factory=dict)
    provenance: list[str] = field(default_factory=list)


def _provenance(rs: list[Run]) -> str:
    seeds = sorted({r.seed for r in rs})
    hashes = sorted({r.checkpoint_hash for r in rs})
    cmds = sorted({r.command for r in rs})
    by_rev: dict[str, list[int]] = {}
    for r in rs:
        by_rev.setdefault(r.revision or "unrecorded", []).append(r.seed)
    revs = "; ".join(f"{rev} ({_seeds_text(s)})" for rev, s in sorted(by_rev.items()))
    return (
        f"runs {', '.join(r.name() for r in rs)}; seeds {seeds}; checkpoint {', '.join(hashes)}; "
        f"command `{'`, `'.join(cmds)}`; code revision {revs}"
    )


def _seeds_text(seeds: list[int]) -> str:
    s = sorted(set(seeds))
    if s and s == list(range(s[0], s[-1] + 1)) and len(s) > 2:
        return f"seeds {s[0]}–{s[-1]} (n={len(s)})"
    return f"seed{'s' if len(s) != 1 else ''} {', '.join(map(str, s))} (n={len(s)})"


def _base_where(rs: list[Run], seeds: list[int]) -> str:
    """Which starts the frozen base of ``seeds`` was measured on, in words: one phrase where
    all agree, else each with its seeds."""
    on: dict[str, list[int]] = defaultdict(list)
    for r in rs:
        if r.seed in seeds:
            on[r.base_on].append(r.seed)
    if len(on) == 1:
        return f", base on {next(iter(on))}"
    return ", base on " + "; on ".join(f"{w} for {_seeds_text(s)}" for w, s in sorted(on.items()))


def _unbased(finals: dict[int, float], bases: dict[int, float]) -> str:
    """The seeds with a final window but no frozen-base evaluation, named apart from the ones
    the row against the base pairs ("" when every seed has both)."""
    left = sorted(set(finals) - set(bases))
    return f" (no base measured: {_seeds_text(left)})" if left else ""


def _scale(rs: list[Run], groups: dict[str, list[Run]] | None = None) -> str:
    """Task, budget, evaluation size and seeds of a group of runs, in words. With ``groups``
    (label -> its runs) whose seeds differ, each group's seeds are named (e.g. the k = 8 runs
    shared with a 10-seed sweep beside 5-seed neighbours)."""
    r0 = rs[0]
    t = r0.train
    bits = [
        f"{r0.task}, {r0.family} base",
        f"{t['total_env_steps']:,} env steps",
        f"{r0.n_episodes}-episode evaluations every {t['eval_every']:,}",
    ]
    if t.get("time_limit_terminal"):
        bits.append("DSRL's time-limit rule")
    seeds = {lab: sorted({r.seed for r in g}) for lab, g in (groups or {}).items()}
    if len({tuple(x) for x in seeds.values()}) > 1:
        bits.append("; ".join(f"{lab}: {_seeds_text(x)}" for lab, x in seeds.items()))
    else:
        bits.append(_seeds_text([r.seed for r in rs]))
    return ", ".join(bits)


def _setting_title(rs: list[Run], sac_sees: bool = True) -> str:
    """The setting in words (``sac_sees``: and how SAC reads a camera, where it has one)."""
    t = rs[0].train
    extra = ", DSRL's time-limit rule" if t.get("time_limit_terminal") else ""
    if sac_sees and rs[0].sac_sees:
        extra += f", SAC on {rs[0].sac_sees}"
    return f"{t['total_env_steps']:,} env steps, {rs[0].n_episodes}-episode evaluations{extra}"


def _own_windows() -> str:
    from pss.experiments.sweeps import SWEEPS

    own = [f"{n} the last {s.final_window}" for n, s in SWEEPS.items() if s.final_window]
    return ", ".join(own) or "none"


class _Builder:
    def __init__(self, args: ReportArgs, runs: list[Run], missing: list[dict], out: Path) -> None:
        self.args, self.runs, self.missing, self.out = args, runs, missing, out
        self.m: dict[Path, CurveMetrics] = {
            r.path: curve_metrics(r, self.window(r), args.threshold) for r in runs
        }
        # where the frozen base was measured on the final window's own starts, the rows against
        # the base pair with that. The file is named by seed only, so it is read only where
        # every run of that seed in the folder plays the same starts: one task, base, schedule
        kinds: dict[tuple, set] = defaultdict(set)
        for r in runs:
            kinds[(r.path.parent, r.seed)].add((r.task, r.checkpoint_hash, r.schedule))
        for r in runs:
            if self.m[r.path].final is not None and len(kinds[(r.path.parent, r.seed)]) == 1:
                r.base_final = final_window_base(r, self.window(r))
        self.rep = Report()

    # -------------------------------------------------------------------------- helpers
    def window(self, r: Run) -> int:
        """The run's final-window length: its sweep's own where the sweep states one."""
        from pss.experiments.sweeps import SWEEPS

        sw = SWEEPS.get(r.sweep) if r.sweep else None
        return sw.final_window if sw is not None and sw.final_window else self.args.window

    def finals(self, rs: list[Run]) -> dict[int, float]:
        return {r.seed: self.m[r.path].final for r in rs if self.m[r.path].final is not None}

    def interval(self, rs: list[Run]) -> Interval | None:
        f = list(self.finals(rs).values())
        return mean_interval(f, self.args.reps, self.args.seed) if f else None

    def cell(self, rs: list[Run]) -> str:
        iv = self.interval(rs)
        if iv is None:
            return "n/a"
        star = "*" if any(r.partial for r in rs) else ""
        return f"{iv.text()}{star}; range {iv.range_text()}"

    def paired_means(self, a: tuple[str, list[Run]], b: tuple[str, list[Run]]) -> str:
        """``"A mean [interval] vs B mean [interval]"`` over the seeds both sides have a final
        window for, the seeds their paired test uses, so that the difference of the two means
        is the test's (``*``: a paired run is partial). The seeds left out are named apart, in
        parentheses and without a semicolon, so that several pairs can share one cell: a seed
        only one side ran, and a run without a final window (the tables keep every seed)."""
        (la, ra), (lb, rb) = a, b
        fa, fb = self.finals(ra), self.finals(rb)
        both = set(fa) & set(fb)
        apart = [
            f"{name} seed {s} at {vals[s]:.3f}"
            for name, vals in ((la, fa), (lb, fb))
            for s in sorted(set(vals) - both)
        ] + [
            f"{name} seed {r.seed} without a final window"
            for name, rs, vals in ((la, ra, fa), (lb, rb, fb))
            for r in sorted(rs, key=lambda r: r.seed)
            if r.seed not in vals
        ]
        if not both:
            return f"{la} vs {lb}: no seed with a final window on both sides ({', '.join(apart)})"

        def side(label: str, rs: list[Run]) -> str:
            paired = [r for r in rs if r.seed in both]
            iv = self.interval(paired)
            star = "*" if any(r.partial for r in paired) else ""
            return f"{label} {iv.text() if iv else 'n/a'}{star}"

        text = f"{side(la, ra)} vs {side(lb, rb)}"
        if apart:
            text += f", over the paired seeds (not paired: {', '.join(apart)})"
        return text

    def mean_and_range(self, rs: list[Run], iv: Interval | None) -> str:
        """Two table cells, ``mean [interval] | range``, with ``*`` where a run is partial."""
        if iv is None:
            return "n/a | —"
        star = "*" if any(r.partial for r in rs) else ""
        return f"{iv.text()}{star} | {iv.range_text()}"

    def figure(self, name: str) -> str:
        self.rep.figures.append(name)
        return f"![{name}]({name})"

    # -------------------------------------------------------------------------- sections
    def header(self) -> None:
        a, md = self.args, self.rep.md
        trained = [r for r in self.runs if r.reused_from is None]
        reused = len(self.runs) - len(trained)
        resumed = sum(1 for r in trained if r.resumed)
        md += [
            "# PSS report",
            "",
            f"Generated by `pss report {' '.join(_shown(Path(d)) for d in a.dirs)} --out {_shown(self.out)}` from "
            f"{len(trained)} trained run(s)"
            + (f" and {reused} reused from another sweep folder" if reused else "")
            + (f"; {resumed} of them were killed and resumed" if resumed else "")
            + ". Copies of a run in several sweep folders count once.",
            "",
            f"Per run (docs/protocol.md): final-window mean = the mean of the last {a.window} evaluations "
            f"(Flow-Lift: at or before 2e6 steps; a sweep that states its own window uses it: "
            f"{_own_windows()}); stable-{int(a.threshold * 100)} = the env step of the third "
            f"of the first three consecutive evaluations >= {a.threshold}; late std = population std over the "
            "final 20 % of the evaluations, rounded up (3 of 11), with the rounded-down window (2 of 11) "
            "beside it (a window of one evaluation has no spread: shown as —, never tested); "
            f"regressions = evaluations below {a.threshold} after the first one at or above it.",
            "",
            f"Over seeds: an interval is a Student-t 95 % interval of the mean below {T_BELOW} runs (cut to [0, 1] "
            "where it runs past a success rate's range, and then labelled so) and rliable's "
            f"stratified bootstrap ({a.reps} resamples) from {T_BELOW} on, labelled with its method and n; the "
            "range of the seeds is shown as a range, never as an interval; the IQM is shown from "
            f'{IQM_MIN} runs. A claim "A > B" is tested on the seeds both ran: the mean difference with a '
            "paired-by-seed t interval (cut to [-1, 1] where it runs past it, and then labelled so) "
            "and p-value, Welch's p beside it; the verdict is *confirmed* when the "
            "interval lies above 0, *contradicted* when it lies below, *not distinguishable* otherwise.",
            "",
        ]

    def missing_and_partial(self) -> None:
        md = self.rep.md
        partial = [r for r in self.runs if r.partial]
        if not (partial or self.missing):
            return
        md += [
            "## Missing and partial runs",
            "",
            "| run | state | evaluations | folder |",
            "|---|---|---|---|",
        ]
        for r in partial:
            md.append(
                f"| {r.name()} | partial ({r.status}) | {len(r.steps)} of {r.expected_evals} | `{_shown(r.path)}` |"
            )
        for m in self.missing:
            md.append(
                f"| {m['run']} | missing (sweep {m['sweep']}) | 0 | `{_shown(Path(m['folder']))}` |"
            )
        md += [
            "",
            "Partial runs are included below with their evaluations so far and marked `*`.",
            "",
        ]

    def spectra(self) -> None:
        md = self.rep.md
        spectra: dict[str, dict] = {}
        for r in self.runs:
            if r.spectrum and r.spectrum.get("checkpoint_hash"):
                spectra.setdefault(r.spectrum["checkpoint_hash"], r.spectrum)
        if not spectra:
            return
        fig_spectra(list(spectra.values()), self.out / "spectra.png")
        md += ["## Decoder-response spectra", "", self.figure("spectra.png"), ""]
        md += [
            "| base | D | E(2) | E(4) | E(8) | isotropic 8/D | N | checkpoint |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for h, s in spectra.items():
            e = s["energy"]
            d = len(e)
            md.append(
                f"| {s.get('task')} {s.get('family')} | {d} | {e[min(1, d - 1)]:.3f} | {e[min(3, d - 1)]:.3f} | "
                f"{e[min(7, d - 1)]:.3f} | {min(8, d) / d:.3f} | {s.get('N')} | {h} |"
            )
        md += ["", f"Paper: E(8) {PAPER_E8}.", ""]

    def main_comparison(self) -> None:
        a, md = self.args, self.rep.md
        pairs: dict[tuple, dict[str, list[Run]]] = defaultdict(dict)
        by_cond: dict[tuple, list[Run]] = defaultdict(list)
        for r in self.runs:
            if r.kind == "ablation":  # one factor at a time on one seed: scripts/diagnosis_table.py
                continue
            if _adaptive(r):  # the adaptive-basis section compares them
                continue
            if r.kind == "encoder":  # the SAC-encoder section compares them
                continue
            by_cond[r.condition].append(r)
        for (task, fam, mode, k, basis, setting), rs in by_cond.items():
            if mode == "full":
                pairs[(task, fam, setting)]["full latent"] = rs
            elif basis == "top" and k == 8:
                pairs[(task, fam, setting)]["PSS k=8"] = rs
        if not pairs:
            return
        md += ["## Learning curves and Table II (full latent vs PSS)", ""]
        table = [
            "| generator | task | setting | full latent | PSS | PSS − full latent | verdict (PSS > full) | paper full / PSS | base |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        n_ev = max((len(r.rates) for r in self.runs), default=0)
        up, down = (late_window(n_ev), late_window(n_ev, rounding="floor")) if n_ev else (0, 0)
        claims = [
            f"| generator | task | setting | condition | stable-80 step (per seed) | late std, last {up} of {n_ev} (last {down}) | binomial noise of one evaluation | regressions (sum) |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for (task, fam, setting), groups in sorted(pairs.items(), key=lambda x: str(x[0])):
            rs_all = [r for rs in groups.values() for r in rs]
            title = f"{fam} on {task} ({_setting_title(rs_all)})"
            f = f"curves_{_slug(task)}_{_slug(fam)}_{_slug(str(setting))}.png"
            fig_curves(groups, self.out / f, title, a.reps, a.seed)
            md += [f"### {title}", "", self.figure(f), ""]
            full, pss = groups.get("full latent"), groups.get("PSS k=8")
            test = (
                paired_test(self.finals(pss), self.finals(full), ("PSS", "full latent"))
                if full and pss
                else None
            )
            paper = PAPER_TABLE_II.get((fam, task))
            base = [r.base_rate for r in rs_all if r.base_rate is not None]
            table.append(
                f"| {fam} | {task} | {_setting_title(rs_all)} | {self.cell(full) if full else '—'} | "
                f"{self.cell(pss) if pss else '—'} | {test.text() if test else '—'} | "
                f"{test.verdict if test else '—'} | "
                f"{f'{paper[0]:.3f} / {paper[1]:.3f}' if paper else '— (no paper run)'} | "
                f"{_fmt(float(np.mean(base))) if base else '—'} |"
            )
            for lab, rs in groups.items():
                self.rep.aggregates[f"{fam} {task} {setting} {lab}"] = (
                    asdict(self.interval(rs)) if self.interval(rs) else {}
                )
                self.rep.provenance.append(
                    f"- {fam} {task} {_setting_title(rs)} {lab}: {_provenance(rs)}"
                )
                ms = [self.m[r.path] for r in rs]
                noise = binomial_noise(float(np.mean([x.late_mean for x in ms])), rs[0].n_episodes)
                claims.append(
                    f"| {fam} | {task} | {_setting_title(rs)} | {lab} | "
                    f"{', '.join('never' if x.stable is None else f'{x.stable:,}' for x in ms)} | "
                    f"{_fmt(float(np.mean([x.late_std for x in ms])))} "
                    f"({_fmt(float(np.mean([x.late_std_floor for x in ms])))}) | "
                    f"{noise:.3f} | {sum(x.regressions for x in ms)} |"
                )
            if test is not None:
                p, lo, hi = probability_of_improvement(
                    list(self.finals(pss).values()),
                    list(self.finals(full).values()),
                    a.reps,
                    a.seed,
                )
                n_pss, n_full = len(self.finals(pss)), len(self.finals(full))
                # as for means (T_BELOW): a bootstrap over a few seeds only resamples their own
                # spread (one seed a side, or every PSS seed above every full one, gives
                # [1.00, 1.00]), so below T_BELOW the point estimate stands alone
                if min(n_pss, n_full) >= T_BELOW:
                    ci = f"[{lo:.2f}, {hi:.2f}] (rliable, stratified bootstrap, n = {n_pss} and {n_full})"
                else:
                    lo = hi = None
                    ci = (
                        f"(n = {n_pss} and {n_full}; no interval below {T_BELOW} seeds a side, "
                        "where a bootstrap only resamples the seeds' spread: the paired test in "
                        "Table II decides)"
                    )
                self.rep.aggregates[f"poi {fam} {task} {setting}"] = (p, lo, hi)
                md += [f"P(PSS > full latent) over seeds, final-window means: {p:.2f} {ci}.", ""]
                self.claims_main(fam, task, full, pss, test, paper)
        md += ["Table II: final-window mean over seeds (`*`: includes partial runs).", ""]
        md += table + ["", "Per condition: stable-80, late-training variability, regressions.", ""]
        md += claims + [""]

    def claims_main(self, fam, task, full, pss, test: PairedTest, paper) -> None:
        scale = _scale(full + pss)
        measured = self.paired_means(("PSS", pss), ("full", full))
        family = _family(full + pss)
        self.rep.claims.append(
            Claim.tested(
                "PSS ≥ full latent (final-window mean)",
                f"{fam.title()}-{task}: PSS {paper[1]:.3f} vs full {paper[0]:.3f}"
                if paper
                else "Diffusion PSS 0.981 / 0.884 / 0.878 vs full 0.981 / 0.831 / 0.716 (Lift / Can / Square, D = 28)",
                scale,
                measured,
                test,
                family,
            )
        )
        self.claims_base(fam, task, full, pss, scale, family)
        # stable-80: earlier on how many seeds (never = later than any step), sign test
        sf = {r.seed: self.m[r.path].stable for r in full}
        sp = {r.seed: self.m[r.path].stable for r in pss}
        seeds = sorted(set(sf) & set(sp))
        inf = float("inf")
        wins = sum(1 for s in seeds if (sp[s] or inf) < (sf[s] or inf))
        losses = sum(1 for s in seeds if (sp[s] or inf) > (sf[s] or inf))
        neither = sum(1 for s in seeds if sp[s] is None and sf[s] is None)
        p = sign_test(wins, losses)
        v = (
            "too few seeds"
            if len(seeds) < 2
            else "confirmed"
            if p < 0.05 and wins > losses
            else "contradicted"
            if p < 0.05 and losses > wins
            else "not distinguishable"
        )
        self.rep.claims.append(
            Claim(
                "PSS reaches stable-80 earlier",
                "earlier in all four non-ceiling pairs, the same checkpoint in the ceiling one",
                scale,
                f"earlier on {wins}, later on {losses}, the same step on "
                f"{len(seeds) - wins - losses - neither}, reached by neither on {neither} of "
                f"{len(seeds)} seeds",
                f"sign test p = {p:.3g} (n = {wins + losses} untied seeds)",
                v,
                family,
            )
        )
        # late variability: full - PSS > 0 means PSS varies less. Each run's std is over its own
        # final 20 %; a window of one evaluation has no spread (late_variability gives nan): it is
        # named as such and never tested, and a run without one (a short partial run) drops out.
        # The means shown are over the seeds the paired test uses.
        lengths = {len(r.rates) for r in full + pss}
        n_ev = max(lengths)
        up, down = late_window(n_ev), late_window(n_ev, rounding="floor")  # down <= up
        windows = [(k, attr) for k, attr in ((up, "late_std"), (down, "late_std_floor")) if k >= 2]
        noise = binomial_noise(
            float(np.mean([self.m[r.path].late_mean for r in pss])), pss[0].n_episodes
        )
        stds, tests, verdicts = [], [], []
        first: PairedTest | None = None
        for k, attr in windows:
            lf = {r.seed: getattr(self.m[r.path], attr) for r in full}
            lp = {r.seed: getattr(self.m[r.path], attr) for r in pss}
            both = sorted(s for s in set(lf) & set(lp) if np.isfinite(lf[s]) and np.isfinite(lp[s]))
            lf, lp = {s: lf[s] for s in both}, {s: lp[s] for s in both}
            lt = paired_test(lf, lp, ("full latent", "PSS"))
            first = first or lt
            shown = (
                f"PSS {np.mean(list(lp.values())):.3f}, full {np.mean(list(lf.values())):.3f}"
                if both
                else "no seed with this window on both sides"
            )
            own = ", shorter runs over their own last 20 %" if len(lengths) > 1 else ""
            stds.append(f"last {k} of {n_ev} evaluations{own}: {shown}")
            tests.append(f"last {k}: {lt.text()}")
            verdicts.append((k, lt.verdict))
        if down < 2:
            stds.append("last 1: one evaluation, no spread, not tested")
        note = ""
        if not verdicts:
            verdict = f"too few evaluations ({n_ev}) for a late window of 2"
        elif len({v for _, v in verdicts}) == 1:
            verdict = verdicts[0][1]
        else:
            verdict = f"{verdicts[0][1]} (last {verdicts[1][0]}: {verdicts[1][1]})"
            note = f"last {verdicts[1][0]}: {verdicts[1][1]}"
        claim = Claim(
            "PSS varies less late in training (late std)",
            "lower late std in four of five pairs, fewer regressions in all five",
            scale,
            f"late std, {'; '.join(stds)}; binomial noise of one evaluation {noise:.3f}",
            "; ".join(tests) if tests else "—",
            verdict,
            family,
        )
        if first is not None and first.verdict != "too few seeds":
            claim.p, claim.p_sign_flip, claim.effect, claim.n = (
                first.p_paired,
                first.p_sign_flip,
                first.diff,
                first.n,
            )
            claim.verdict_note = note
        self.rep.claims.append(claim)

    def claims_base(self, fam, task, full, pss, scale: str, family: str) -> None:
        """Each condition against the frozen base it steers: the final-window mean minus the
        base's success, paired by seed (the user's question: did RL make the policy better?).
        The base is measured on the final window's own starts where a ``base_by_eval`` file
        has them (:func:`final_window_base`), else on the first evaluation's; the row says
        which."""
        for lab, rs in (("PSS", pss), ("full latent", full)):
            self.claim_against_base(lab, f"{lab} > the frozen base", rs, scale, family)

    def claim_against_base(self, lab: str, claim: str, rs: list[Run], scale: str, family: str):
        """One claim row: ``rs``'s final-window means minus the frozen base
        (:attr:`Run.base_paired`), paired by seed, with the means over the paired seeds, which
        base they used and the seeds without one. No row where no seed has both."""
        finals = self.finals(rs)
        base = {r.seed: r.base_paired for r in rs if r.base_paired is not None}
        both = sorted(set(finals) & set(base))
        if not both:
            return
        t = paired_test(
            {s: finals[s] for s in both}, {s: base[s] for s in both}, (lab, "frozen base")
        )
        f_mean = float(np.mean([finals[s] for s in both]))
        b_mean = float(np.mean([base[s] for s in both]))
        self.rep.claims.append(
            Claim.tested(
                f"{claim} (final-window mean − base)",
                "the paper's curves start at the base and rise above it",
                scale,
                f"{lab} {f_mean:.3f} vs base {b_mean:.3f} over {_seeds_text(both)}"
                + _base_where(rs, both)
                + _unbased(finals, base),
                t,
                family,
            )
        )

    def ablations(self) -> None:
        a, md = self.args, self.rep.md
        for kind, title, key, paper_map in (
            ("basis", "Basis ablation at k = 8 (Table III)", "basis", PAPER_BASIS),
            ("k", "Dimension sweep (Table III)", "k", PAPER_K),
        ):
            groups: dict[tuple, dict[str, list[Run]]] = defaultdict(lambda: defaultdict(list))
            for r in self.runs:
                if r.mode != "pss" or (r.kind not in (None, kind, "main")):  # never "ablation"
                    continue
                if _adaptive(r):
                    continue
                t = r.train
                if kind == "basis" and t["k"] == 8:
                    groups[(r.task, r.family, r.setting)][t["basis"]].append(r)
                elif kind == "k" and t["basis"] == "top":
                    groups[(r.task, r.family, r.setting)][str(t["k"])].append(r)
            for (task, fam, setting), g in sorted(groups.items(), key=lambda x: str(x[0])):
                if len(g) < 2:
                    continue  # one condition is not an ablation
                labels = sorted(
                    g, key=lambda s: int(s) if s.isdigit() else ["top", "random", "least"].index(s)
                )
                rs_all = [r for lab in labels for r in g[lab]]
                d = len(rs_all[0].spectrum["energy"]) if rs_all[0].spectrum else None
                ivs = {lab: self.interval(g[lab]) for lab in labels}
                f = f"{kind}_{_slug(task)}_{_slug(fam)}_{_slug(str(setting))}.png"
                fig_bars(
                    labels,
                    ivs,
                    self.out / f,
                    f"{title}: {fam} on {task} (D = {d})",
                    key,
                    {lab: list(self.finals(g[lab]).values()) for lab in labels},
                    _base_mean(rs_all),
                )
                md += [
                    f"## {title}: {fam} on {task} ({_setting_title(rs_all)}, D = {d})",
                    "",
                    self.figure(f),
                    "",
                ]
                md += [
                    f"| {key} | final-window mean [interval] | range | IQM (n >= {IQM_MIN}) | stable-80 (per seed) |",
                    "|---|---|---|---|---|",
                ]
                for lab in labels:
                    iv = ivs[lab]
                    q = iqm(list(self.finals(g[lab]).values()))
                    st = ", ".join(
                        "never" if self.m[r.path].stable is None else f"{self.m[r.path].stable:,}"
                        for r in g[lab]
                    )
                    md.append(f"| {lab} | {self.mean_and_range(g[lab], iv)} | {_fmt(q)} | {st} |")
                    self.rep.provenance.append(
                        f"- {kind} {fam} {task} {lab}: {_provenance(g[lab])}"
                    )
                    self.rep.aggregates[f"{kind} {fam} {task} {setting} {lab}"] = (
                        asdict(iv) if iv else {}
                    )
                md += [
                    "",
                    f"The paper's Table III, beside it (Diffusion-Square, D = {PAPER_TABLE_III_D}, final five at 4e6 steps; "
                    "not the same task or D, so not on the same axes):",
                    "",
                    "| " + key + " | " + " | ".join(str(x) for x in paper_map) + " |",
                    "|---|" + "---|" * len(paper_map),
                    "| paper | " + " | ".join(f"{v:.3f}" for v in paper_map.values()) + " |",
                    "",
                ]
                fig_curves(
                    {f"{key}={lab}" if kind == "k" else lab: g[lab] for lab in labels},
                    self.out / f"curves_{f}",
                    f"{title}: {fam} on {task}",
                    a.reps,
                    a.seed,
                )
                md += [self.figure(f"curves_{f}"), ""]
                named = {(f"k={lab}" if kind == "k" else lab): g[lab] for lab in labels}
                self.claims_ablation(kind, g, labels, _scale(rs_all, named), d)

    def claims_ablation(self, kind: str, g, labels: list[str], scale: str, d: int | None) -> None:
        tests: list[PairedTest] = []
        if kind == "basis":
            pairs = [
                (x, y)
                for x, y in (("top", "random"), ("top", "least"), ("least", "random"))
                if x in g and y in g
            ]
            family = _family([r for lab in labels for r in g[lab]])
            for x, y in pairs:
                t = paired_test(self.finals(g[x]), self.finals(g[y]), (x, y))
                self.rep.claims.append(
                    Claim.tested(
                        f"basis: {t.a} > {t.b} at k = 8",
                        f"top 0.838, least 0.498, random 0.346 (Diffusion-Square, D = {PAPER_TABLE_III_D})",
                        scale + (f", D = {d}" if d else ""),
                        self.paired_means((x, g[x]), (y, g[y])),
                        t,
                        family,
                    )
                )
        else:
            ks = sorted(int(x) for x in labels)
            if 8 not in ks:
                return
            i = ks.index(8)
            neighbours = [ks[j] for j in (i - 1, i + 1) if 0 <= j < len(ks)]
            tests = [
                paired_test(self.finals(g["8"]), self.finals(g[str(k)]), ("k=8", f"k={k}"))
                for k in neighbours
            ]
            vs = [t.verdict for t in tests]
            v = (
                "contradicted"
                if "contradicted" in vs
                else "confirmed"
                if vs and all(x == "confirmed" for x in vs)
                else "too few seeds"
                if "too few seeds" in vs
                else "not distinguishable"
            )
            means = "; ".join(
                self.paired_means(("k=8", g["8"]), (f"k={k}", g[str(k)])) for k in neighbours
            )
            claim = Claim(
                "the k sweep peaks at k = 8 (above both neighbours)",
                f"k=2 0.519, k=4 0.714, k=8 0.838, k=16 0.129, k=28 0.445 (Diffusion-Square, D = {PAPER_TABLE_III_D})",
                scale + (f", D = {d}" if d else ""),
                means,
                "; ".join(t.text() for t in tests),
                v,
                _family([r for lab in labels for r in g[lab]]),
            )
            if tests and "too few seeds" not in vs:
                # "above both" is an intersection of two one-sided claims: its p is the larger
                # of the two (intersection-union test), its effect the smaller difference
                worst = min(tests, key=lambda t: t.diff)
                claim.p = max(t.p_paired for t in tests) if worst.diff > 0 else worst.p_paired
                claim.effect, claim.n = worst.diff, min(t.n for t in tests)
                flips = [t.p_sign_flip for t in tests]
                claim.p_sign_flip = max(flips) if None not in flips else None  # type: ignore[type-var]
            self.rep.claims.append(claim)

    def adaptive(self) -> None:
        """State-adaptive bases against the global one (docs/adaptive.md): per base (its
        checkpoint hash), task, k and setting, each ``adapt`` variant's final-window mean, its
        difference from the global basis on the seeds both ran (paired t), and every arm
        against the frozen base. A group is shown where an adaptive run has global runs of the
        same base, k and setting to compare with."""
        a, md = self.args, self.rep.md
        groups: dict[tuple, dict[str, list[Run]]] = defaultdict(lambda: defaultdict(list))
        for r in self.runs:
            t = r.train
            if r.mode == "pss" and r.kind not in ("ablation", "encoder") and t["basis"] == "top":
                key = (r.task, r.family, r.setting, t["k"], r.checkpoint_hash)
                groups[key][t.get("adapt", "global")].append(r)
        for (task, fam, setting, k, ck), g in sorted(groups.items(), key=lambda x: str(x[0])):
            if "global" not in g or len(g) < 2:
                continue  # no adaptive run, or no global runs to compare it with
            labels = sorted(g, key=ADAPT_ORDER.index)
            rs_all = [r for lab in labels for r in g[lab]]
            d = len(rs_all[0].spectrum["energy"]) if rs_all[0].spectrum else None
            horizon = rs_all[0].horizon or "?"  # the chunk length its config.json records
            title = f"State-adaptive bases at k = {k}: {fam} H = {horizon} on {task}"
            ivs = {lab: self.interval(g[lab]) for lab in labels}
            # one figure per group: the base (its hash) and k name it beside the setting
            f = (
                f"adaptive_{_slug(task)}_{_slug(fam)}_k{k}_{_slug(ck or 'base')}_"
                f"{_slug(str(setting))}.png"
            )
            base = _base_mean(rs_all)
            fig_bars(
                labels, ivs, self.out / f, f"{title} (D = {d})", "adapt",
                {lab: list(self.finals(g[lab]).values()) for lab in labels}, base,
            )  # fmt: skip
            md += [f"## {title} ({_setting_title(rs_all)}, D = {d})", "", self.figure(f), ""]
            md += [
                "| adapt | final-window mean [interval] | range | − global (paired by seed) | "
                "frozen base (same seeds) |",
                "|---|---|---|---|---|",
            ]
            glob = self.finals(g["global"])
            for lab in labels:
                iv, fin = ivs[lab], self.finals(g[lab])
                vs = "—"
                if lab != "global":
                    vs = paired_test(fin, glob, (lab, "global")).text()
                md.append(
                    f"| {lab} | {self.mean_and_range(g[lab], iv)} | {vs} | "
                    f"{_fmt(_base_mean(g[lab]))} |"
                )
                self.rep.provenance.append(f"- adaptive {fam} {task} {lab}: {_provenance(g[lab])}")
                self.rep.aggregates[f"adaptive {fam} {task} {setting} k={k} {ck} {lab}"] = (
                    asdict(iv) if iv else {}
                )
            md += [""]
            fig_curves(dict(g), self.out / f"curves_{f}", title, a.reps, a.seed)
            md += [self.figure(f"curves_{f}"), ""]
            scale = _scale(rs_all, dict(g)) + (f", D = {d}" if d else "")
            family = _family(rs_all)
            for lab in labels[1:]:
                t = paired_test(self.finals(g[lab]), glob, (lab, "global"))
                self.rep.claims.append(
                    Claim.tested(
                        f"a state-adaptive basis ({lab}) > the global basis at k = {k}",
                        "not in the paper: its named future work (state-adaptive response bases)",
                        scale,
                        self.paired_means((lab, g[lab]), ("global", g["global"])),
                        t,
                        family,
                    )
                )
            for lab in labels:
                self.claim_against_base(
                    lab, f"PSS with the {lab} basis > the frozen base", g[lab], scale, family
                )

    def encoders(self) -> None:
        """How SAC reads the frames (docs/visual.md): pixel SAC (its own encoder) against the
        visual base's frozen image features, per condition, basis, schedule and base (its
        checkpoint hash), paired by seed, with each arm's wall time. Shown where a ``kind =
        "encoder"`` sweep ran and both arms have runs. Each group's one claim is a Holm family of
        its own, so the adjusted p is the raw one and the rule below reads the claim's verdict."""
        md = self.rep.md
        groups: dict[tuple, dict[str, list[Run]]] = defaultdict(lambda: defaultdict(list))
        for r in self.runs:
            if r.kind == "ablation" or _adaptive(r) or r.sac_sees is None:
                continue
            t = r.train
            key = (r.task, r.family, r.mode, t.get("k") if r.mode == "pss" else None,
                   t.get("basis") if r.mode == "pss" else None, r.schedule, r.checkpoint_hash)  # fmt: skip
            groups[key][r.sac_sees].append(r)
        for key, g in sorted(groups.items(), key=lambda x: str(x[0])):
            task, fam, mode, k, basis, schedule, ck = key
            rs_all = [r for lab in ENCODER_ORDER for r in g.get(lab, [])]
            if set(g) != set(ENCODER_ORDER) or not any(r.kind == "encoder" for r in rs_all):
                continue
            cond = f"PSS k = {k}, {basis} basis" if mode == "pss" else "full latent"
            title = f"SAC's image encoder: {cond}, {fam} visual base on {task}"
            ivs = {lab: self.interval(g[lab]) for lab in ENCODER_ORDER}
            name = f"{_slug(task)}_{_slug(fam)}_{_slug(cond)}_{_slug(ck or 'base')}_{_slug(str(schedule))}"
            f = f"encoder_{name}.png"
            fig_bars(
                ENCODER_ORDER, ivs, self.out / f, title, "SAC on",
                {lab: list(self.finals(g[lab]).values()) for lab in ENCODER_ORDER},
                _base_mean(rs_all),
            )  # fmt: skip
            md += [f"## {title} ({_setting_title(rs_all, sac_sees=False)})", "", self.figure(f), ""]
            md += [
                "| SAC on | final-window mean [interval] | range | wall time a run, mean (runs) | "
                "frozen base (same seeds) |",
                "|---|---|---|---|---|",
            ]
            walls: dict[str, float | None] = {}
            for lab in ENCODER_ORDER:
                iv = ivs[lab]
                w = [r.wall_s for r in g[lab] if r.wall_s is not None and not r.partial]
                walls[lab] = float(np.mean(w)) if w else None
                wall = f"{walls[lab]:,.0f} s ({len(w)})" if walls[lab] is not None else "—"
                md.append(
                    f"| {lab} | {self.mean_and_range(g[lab], iv)} | {wall} | "
                    f"{_fmt(_base_mean(g[lab]))} |"
                )
                self.rep.provenance.append(
                    f"- encoder {fam} {task} {cond} {lab}: {_provenance(g[lab])}"
                )
                self.rep.aggregates[f"encoder {fam} {task} {cond} {ck} {schedule} {lab}"] = (
                    asdict(iv) if iv else {}
                )
            test = paired_test(
                self.finals(g["pixels"]), self.finals(g["base features"]),
                ("pixels", "base features"),
            )  # fmt: skip
            # a family of one claim: Holm leaves its p as it is, so this is the claim's verdict
            v = verdict_from_p(test.p_paired, test.diff, test.n)
            # unfinished: a partial run, or one its encoder sweep lists that has not started
            sweeps = {r.sweep for r in rs_all if r.kind == "encoder"}
            going = sum(r.partial for r in rs_all) + sum(m["sweep"] in sweeps for m in self.missing)
            md += ["", f"Pixel SAC against the base's features, paired by seed: {test.text()}."]
            md += ["", self._default_encoder(v, walls, going), ""]
            fig_curves(dict(g), self.out / f"curves_{f}", title, self.args.reps, self.args.seed)
            md += [self.figure(f"curves_{f}"), ""]
            self.rep.claims.append(
                Claim.tested(
                    "pixel SAC (its own encoder) > SAC on the visual base's frozen features",
                    "not in the paper: dsrl_pi0 trains a pixel encoder; the base's encoder is the "
                    "cheaper choice",
                    _scale(rs_all, dict(g)) + f", {cond}",
                    self.paired_means(
                        ("pixels", g["pixels"]), ("base features", g["base features"])
                    ),
                    test,
                    f"{_family(g['pixels'])} ({cond}, base {ck}, {_setting_title(rs_all, False)})",
                )
            )

    @staticmethod
    def _default_encoder(verdict: str, walls: dict[str, float | None], going: int) -> str:
        """The rule of docs/visual.md, applied to the data: the cheaper encoder is the visual
        presets' default unless the dearer one learns better by the paired test (``verdict``:
        the claim "pixels > base features"). ``going``: runs not finished, in either arm."""
        if going:
            return f"{going} run{'s' if going != 1 else ''} still going: no decision yet."
        if any(w is None for w in walls.values()):
            return "Which is cheaper needs the wall time of a finished run of each arm: no decision yet."
        w_px, w_bf = walls["pixels"], walls["base features"]
        assert w_px is not None and w_bf is not None
        if abs(w_px - w_bf) <= WALL_TIE * min(w_px, w_bf):  # no cheaper arm: the default stands
            cheap, dear = "base features", "pixels"
            cost = (
                f"Cost: the arms' wall times a run are within {WALL_TIE:.0%} of each other "
                f"({w_bf:,.0f} s and {w_px:,.0f} s), so neither is the cheaper and the shipped "
                "default, base features, stands in for the cheaper."
            )
        else:
            cheap, dear = (
                ("pixels", "base features") if w_px < w_bf else ("base features", "pixels")
            )
            ratio = max(w_px, w_bf) / max(min(w_px, w_bf), 1e-9)
            cost = f"Cost: {cheap} is the cheaper; {dear} takes {ratio:.1f}x its wall time a run."
        better = {"confirmed": "pixels", "contradicted": "base features"}.get(verdict)
        if verdict == "too few seeds":
            outcome = "too few paired seeds to test, so no decision yet"
        elif better == dear:
            outcome = f"the dearer {dear} learns better by the paired test, so it is the default"
        else:
            outcome = (
                f"the dearer {dear} does not learn better by the paired test "
                f"({verdict}), so the cheaper {cheap} is the default"
            )
        return (
            f"{cost} The rule (docs/visual.md: the cheaper encoder unless the other learns "
            f"better) gives: {outcome}."
        )

    def every_run(self) -> None:
        md = self.rep.md
        md += [
            "## Every run",
            "",
            "`resumed`: killed and continued from its checkpoint; `reused`: copied from another sweep folder (counted once).",
            "",
            "| run | task | family | mode | k | basis | seed | evaluations | final-window | stable-80 | late std | regressions | last | base (first evaluation; final window where measured) | history |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]

        def key(r: Run) -> tuple:
            return (r.task, r.family, r.mode, r.train["k"], r.train["basis"], r.seed, str(r.path))

        for r in sorted(self.runs, key=key):
            m = self.m[r.path]
            hist = (
                ", ".join(
                    x
                    for x, on in (("resumed", r.resumed), ("reused", r.reused_from is not None))
                    if on
                )
                or "—"
            )
            md.append(
                f"| {r.name()}{'*' if r.partial else ''} | {r.task} | {r.family} | {r.mode} | "
                f"{r.train['k'] if r.mode == 'pss' else '—'} | {r.train['basis'] if r.mode == 'pss' else '—'} | {r.seed} | "
                f"{len(r.steps)}/{r.expected_evals} | {_fmt(m.final) if m.final is not None else 'n/a: ' + m.final_note} | "
                f"{'never' if m.stable is None else f'{m.stable:,}'} | {_fmt(m.late_std)} | {m.regressions} | "
                f"{_fmt(float(r.rates[-1])) if len(r.rates) else '—'} | {_fmt(r.base_rate)}{f'; final window {r.base_final:.3f}' if r.base_final is not None else ''} | {hist} |"
            )
        if len(self.runs) == 1:
            r = self.runs[0]
            fig_curves(
                {r.mode: [r]}, self.out / "curve.png", r.name(), self.args.reps, self.args.seed
            )
            md += ["", self.figure("curve.png")]
        md += [""]

    def claims_section(self) -> None:
        if not self.rep.claims:
            return
        self.rep.md += (
            ["## The paper's claims, measured here", ""] + claims_table(self.rep.claims) + [""]
        )

    def provenance(self) -> None:
        self.rep.md += ["## Where every number comes from", ""]
        self.rep.md += sorted(set(self.rep.provenance)) or [
            f"- {r.name()}: {_provenance([r])}" for r in self.runs
        ]
        self.rep.md += [""]


def _p(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.3g}"


def claims_table(claims: list[Claim]) -> list[str]:
    """The claims as a markdown table (what ``claims.md`` and the README's table hold), then the
    families their p-values were adjusted in."""
    rows = [
        "| the paper's claim | paper (its scale) | scale here | result here | test | p (paired t) "
        f"| p (Holm, family) | sign-flip p (n ≤ {SIGN_FLIP_MAX_N}) | verdict | family |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in claims:
        flip = _p(c.p_sign_flip) + (" (disagrees)" if c.sign_flip_disagrees else "")
        rows.append(
            f"| {c.claim} | {c.paper} | {c.scale} | {c.result} | {c.test} | {_p(c.p)} | "
            f"{_p(c.p_holm)} | {flip} | **{c.verdict}** | {c.family or '—'} |"
        )
    families: dict[str, int] = defaultdict(int)
    for c in claims:
        if c.p is not None:
            families[c.family] += 1
    if families:
        rows += [
            "",
            "Verdicts read the paired-t p Holm-adjusted within its family (the rows one sweep "
            f"tests; α = {ALPHA}): "
            + "; ".join(f"{f}: {n} tested row{'s' if n != 1 else ''}" for f, n in families.items())
            + ". Stable-80 rows keep their sign test, outside the families; a late-std row's second "
            "window, in brackets, is its unadjusted verdict. The sign-flip p is "
            f"exact over the 2^n sign patterns; its floor is 2/2^n (0.25 at n = 3, 0.0625 at "
            f"n = 5), so below n = 6 it cannot reach {ALPHA}: 'disagrees' marks a row where it "
            "and the adjusted t verdict differ about significance.",
        ]
    return rows


def build_report(args: ReportArgs) -> Path:
    for name, ok, expected in (
        ("window", args.window >= 1, "an integer >= 1 (the paper: 5)"),
        ("threshold", 0 < args.threshold <= 1, "a success rate in (0, 1] (the paper: 0.8)"),
        ("reps", args.reps >= 100, "an integer >= 100"),
    ):
        if not ok:
            raise PSSError(f"field '{name}' must be {expected}, got {getattr(args, name)!r}")
    check_output_dir(args.out, "out")
    runs, missing = load_runs(tuple(args.dirs))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from pss.utils.common import progress_bar

    stages = [
        ("curve metrics", lambda: None),
        ("header", lambda: b.header()),
        ("missing and partial runs", lambda: b.missing_and_partial()),
        ("spectra", lambda: b.spectra()),
        ("Table II and curves", lambda: b.main_comparison()),
        ("ablations", lambda: b.ablations()),
        ("adaptive bases", lambda: b.adaptive()),
        ("SAC's image encoder", lambda: b.encoders()),
        ("claims", lambda: (adjust(b.rep.claims), b.claims_section())),
        ("every run", lambda: b.every_run()),
        ("provenance", lambda: b.provenance()),
    ]
    with progress_bar(
        total=len(stages),
        desc=f"report ({len(runs)} runs)",
        unit="stage",
        disable=not args.progress,
    ) as bar:
        bar.set_postfix_str("curve metrics")
        b = _Builder(args, runs, missing, out)
        for name, stage in stages:
            bar.set_postfix_str(name)
            stage()
            bar.update(1)
    md = "\n".join(b.rep.md) + "\n"
    (out / "report.md").write_text(md)
    (out / "claims.md").write_text("\n".join(claims_table(b.rep.claims)) + "\n")
    write_json(out / "claims.json", [asdict(c) for c in b.rep.claims])
    write_json(out / "aggregates.json", b.rep.aggregates)
    (out / "report.html").write_text(_html(md, out))
    stale = {"curve.png", "spectra.png"} | {
        p.name
        for pat in ("curves_*.png", "basis_*.png", "k_*.png", "adaptive_*.png", "encoder_*.png")
        for p in out.glob(pat)
    }
    for name in stale - set(b.rep.figures):  # figures of an earlier report of other runs
        (out / name).unlink(missing_ok=True)
    return out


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
        "body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;line-height:1.4}"
        "table{border-collapse:collapse;margin:1em 0;font-size:13px}"
        "td,th{border:1px solid #ccc;padding:3px 7px;text-align:left;vertical-align:top}th{background:#f2f2f2}"
        "img{max-width:640px}code{background:#f5f5f5;padding:0 3px}"
    )
    return f"<!doctype html><html><head><meta charset='utf-8'><title>PSS report</title><style>{style}</style></head><body>{''.join(body)}</body></html>\n"


def _inline(s: str) -> str:
    import html

    s = html.escape(s)
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    s = re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", s)
    return re.sub(r"(?<![\w*])\*([^*]+)\*(?![\w*])", r"<i>\1</i>", s)
