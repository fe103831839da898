"""Reading run and sweep folders for the report: only the small files a run keeps
(``config.json``, ``evals.csv``, ``metrics.jsonl``, ``spectrum.json``; a sweep's ``sweep.json``,
``status.json``, ``done.json``), so a committed campaign regenerates its report without
checkpoints or replay."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pss.errors import PSSError
from pss.experiments.report.paper import REPORTING_HORIZON
from pss.learning.run_folder import read_evals
from pss.utils.common import read_json
from pss.utils.stats import (
    TooFewEvaluations,
    final_window_mean,
    late_variability,
    late_window,
    post_threshold_regressions,
    stable_step,
)

FIRST_EVALUATION = "the first evaluation's starts"
FINAL_WINDOW = "the final window's starts"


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
    resumed: bool = False
    """The run was killed and resumed at least once (its metrics.jsonl holds a resume event)."""
    reused_from: str | None = None
    """The sweep copied this finished run from a sibling sweep instead of training it."""
    revision: str = ""
    """The git revision of the code that trained the run (config.json), or "" if unrecorded."""
    horizon: int | None = None
    """The base's chunk length H (config.json's generator), or None if unrecorded."""
    wall_s: float | None = None
    """The run's wall time at its last evaluation (evals.csv), or None if unrecorded."""
    base_final: float | None = None
    """The frozen base on the final window's own starts (:func:`final_window_base`), where it
    was measured; :attr:`base_rate` stays the first evaluation's (``base_eval.json``)."""

    @property
    def seed(self) -> int:
        return int(self.train["seed"])

    @property
    def base_paired(self) -> float | None:
        """The base a row against the frozen base pairs the final window with: on the window's
        own starts where measured, else the first evaluation's."""
        return self.base_final if self.base_final is not None else self.base_rate

    @property
    def base_on(self) -> str:
        """Which starts :attr:`base_paired` was measured on."""
        return FINAL_WINDOW if self.base_final is not None else FIRST_EVALUATION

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
    def sac_sees(self) -> str | None:
        """How SAC reads the frames where its observation has a camera: ``"pixels"`` (its own
        encoder, ``sac_image_encoder = sac``) or ``"base features"`` (the visual base's frozen
        encoder, ``base``); None for a state-only observation."""
        t = self.train
        if not (t.get("visual_base") or t.get("camera")):
            return None
        return "base features" if t.get("sac_image_encoder") == "base" else "pixels"

    @property
    def schedule(self) -> tuple:
        """Budget, schedule, evaluation size, warm-up and the time-limit rule."""
        t = self.train
        return (
            t["total_env_steps"],
            t["eval_every"],
            t.get("eval_episodes", self.n_episodes),
            t.get("warmup_steps"),
            bool(t.get("time_limit_terminal", False)),
        )

    @property
    def setting(self) -> tuple:
        """What makes two runs of a condition comparable: the :attr:`schedule` and, where SAC
        observes a camera, how it reads the frames (:attr:`sac_sees`): a pixel SAC and one on
        the base's features are two conditions, not two seeds of one."""
        return self.schedule + ((self.sac_sees,) if self.sac_sees else ())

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
            self.setting,
        )

    @property
    def partial(self) -> bool:
        return self.status != "done" or len(self.steps) < self.expected_evals

    def name(self) -> str:
        return self.path.name


def _read_evals(path: Path) -> tuple[np.ndarray, np.ndarray, int, float | None]:
    rows = read_evals(path)  # checked; a repeated step is dropped with a warning
    steps = np.array([int(r["env_steps"]) for r in rows], dtype=np.int64)
    rates = np.array([float(r["success_rate"]) for r in rows])
    n = int(rows[0]["n_episodes"]) if rows else 0
    wall = rows[-1].get("wall_s") if rows else None
    return steps, rates, n, float(wall) if wall not in (None, "") else None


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
            except (OSError, PSSError):
                continue
            if "train" not in rec:
                continue  # a pretraining folder, not an RL run
            seen.add(rd)
            steps, rates, n, wall = _read_evals(rd / "evals.csv")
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
                resumed=_resumed(rd),
                reused_from=_reused_from(rd),
                revision=str(rec.get("git_revision") or ""),
                horizon=(rec.get("generator") or {}).get("horizon"),
                wall_s=wall,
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


def _reused_from(run_dir: Path) -> str | None:
    st = run_dir.parent / "status.json"
    if not st.exists():
        return None
    try:
        return read_json(st).get(run_dir.name, {}).get("reused_from") or None
    except (OSError, PSSError, AttributeError):
        return None


def _resumed(run_dir: Path) -> bool:
    p = run_dir / "metrics.jsonl"
    return p.exists() and '"event": "resume"' in p.read_text()


def dedupe(runs: list[Run]) -> list[Run]:
    """One run per (condition, seed, checkpoint): a sweep that reused a sibling's finished run
    holds a copy of it, which must not count as a second seed. Reused copies go last, so the
    original is kept where both are present."""
    keep: dict[tuple, Run] = {}
    for r in sorted(runs, key=lambda r: r.reused_from is not None):
        keep.setdefault(_copy_key(r), r)
    return [r for r in runs if keep.get(_copy_key(r)) is r]


def _copy_key(r: Run) -> tuple:
    """What makes two run folders copies of one run: the condition, seed and checkpoint, and
    every other field that changes what is learned (two ablation runs of one condition and seed
    that differ in, say, the update ratio are two runs, not a run and its copy)."""
    from pss.learning.run_folder import current_form

    try:
        form = current_form(r.train)
    except PSSError:  # a record this PSS cannot read: its raw form
        form = dict(r.train)
    free = _free_fields()
    learned = json.dumps(
        {k: v for k, v in form.items() if k not in free}, sort_keys=True, default=str
    )
    return (r.condition, r.seed, r.checkpoint_hash, learned)


def _free_fields() -> frozenset[str]:
    from pss.learning.config import TrainConfig
    from pss.utils.fields import operational_fields

    return operational_fields(TrainConfig) | {"name", "run_dir", "total_env_steps"}


def final_window_base(run: Run, window: int) -> float | None:
    """The frozen base's success on the final window's own starts, pooled over its episodes,
    or None where it was not measured.

    A run's ``i``-th evaluation plays the starts of ``runner.eval_seeds(cfg, i)``, which depend
    on its seed only, so every run of a seed in one sweep plays the same starts at the same
    index. ``scripts/base_by_evaluation.py RUN --last N`` evaluates the frozen base on them and
    writes ``base_by_eval-s<seed>.csv`` beside the runs. Against the first evaluation's starts
    (``base_eval.json``) this pairs the final window with the base on the very episodes it
    played, and on as many of them (docs/protocol.md). Used only where the file has every
    evaluation of the window at the run's own index, env steps and episode count."""
    path = run.path.parent / f"base_by_eval-s{run.seed}.csv"
    n_ev = len(run.steps)
    if _horizon(run) or window < 1 or n_ev < window:
        return None
    wanted = [(i, int(run.steps[i]), run.n_episodes) for i in range(n_ev - window, n_ev)]
    counts = base_counts_on(path, wanted)
    return counts[0] / counts[1] if counts and counts[1] else None


def base_counts_on(path: Path, wanted: list[tuple[int, int, int]]) -> tuple[int, int] | None:
    """``(successes, episodes)`` of the frozen base pooled over the evaluations ``wanted``, each
    ``(index, env_steps, n_episodes)``, from a ``base_by_eval-s<seed>.csv`` written by
    ``scripts/base_by_evaluation.py``; None unless the file has every one of them at that index,
    env steps and episode count (a file measured for another schedule, or damaged, measures
    nothing)."""
    if not path.exists():
        return None
    succ = eps = 0
    try:
        with open(path, newline="") as f:
            got = {(int(r["index"]), int(r["env_steps"])): r for r in csv.DictReader(f)}
        for i, steps, n_episodes in wanted:
            row = got.get((i, steps))
            if row is None or int(row["n_episodes"]) != n_episodes:
                return None
            n = int(row["n_episodes"])
            succ, eps = succ + round(float(row["success_rate"]) * n), eps + n
    except (OSError, KeyError, TypeError, ValueError):  # a damaged file measures nothing
        return None
    return succ, eps


@dataclass
class CurveMetrics:
    final: float | None
    final_note: str
    stable: int | None
    late_std: float
    """Over the final 20 % of the evaluations, rounded up (3 of 11)."""
    late_std_floor: float
    """The same window rounded down (2 of 11), shown beside it."""
    late_mean: float
    """Mean success over the rounded-up window (for the binomial-noise reference)."""
    regressions: int


def _horizon(run: Run) -> int | None:
    """The paper's reporting horizon for a paper-scale run (its final window is over env steps,
    not the last evaluations), None for the CPU-scale runs."""
    return (
        REPORTING_HORIZON.get((run.family, run.task))
        if run.train["total_env_steps"] > 2_000_000
        else None
    )


def curve_metrics(run: Run, window: int, threshold: float) -> CurveMetrics:
    horizon = _horizon(run)
    try:
        final = (
            final_window_mean(run.rates, window, run.steps, horizon)
            if horizon
            else final_window_mean(run.rates, window)
        )
        note = ""
    except TooFewEvaluations as e:
        final, note = None, str(e)
    k = late_window(len(run.rates)) if len(run.rates) else 0
    return CurveMetrics(
        final,
        note,
        stable_step(run.steps, run.rates, threshold),
        late_variability(run.rates, rounding="ceil"),
        late_variability(run.rates, rounding="floor"),
        float(np.mean(run.rates[-k:])) if k else float("nan"),
        post_threshold_regressions(run.rates, threshold),
    )
