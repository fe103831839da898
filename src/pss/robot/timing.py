"""``pss robot report SESSION_DIR``: the paper's timing profile of a robot session.

From ``session.jsonl`` (phase events) it splits the wall clock into online interaction and the
concurrent reset-and-learning window, splits interaction into motion, settling, inference and
env/I/O (observing, labelling and the rest), and shows the SAC update time of every reset
against the reset's duration; from ``deploy.jsonl`` (if present) the aggregation statistics.
Writes ``timing.json`` and ``timing.png``.

On a virtual clock the log's learning times are the cost model's (docs/robot.md); the measured
durations of the same updates come from ``updates.jsonl``, and the profile gives both. With
``--control`` it puts sessions with overlap beside sessions of the overlap-disabled control
(``pss robot train --no-overlap``), paired by seed: total time, interaction, reset, learning
and added wait, each with the difference and its paired-t interval over sessions, on the
measured learning time (``timing_comparison.json`` / ``.md``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from pss.errors import PSSError
from pss.utils.common import write_json
from pss.utils.paths import check_output_dir


@dataclass
class RobotReportArgs:
    """Draw the timing profile of a robot session (timing.png, timing.json)."""

    session_dir: tyro.conf.Positional[tuple[Path, ...]]
    """One or more `pss robot train` session folders (each holds session.jsonl); each gets its
    timing.json and timing.png."""
    out: Path | None = None
    """Output folder (default: the session folder; with several sessions, the first one's
    parent for the comparison)."""
    control: tuple[Path, ...] = ()
    """Sessions of the overlap-disabled control (`pss robot train --no-overlap`), paired with
    SESSION_DIR by seed: writes timing_comparison.json and timing_comparison.md."""


def _events(path: Path) -> list[dict]:
    out = []
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by a kill
        if isinstance(rec, dict):
            out.append(rec)
    return out


def timing_profile(session_dir: Path) -> dict:
    path = Path(session_dir) / "session.jsonl"
    if not path.exists():
        raise PSSError(f"'{session_dir}' is not a robot session folder (no session.jsonl)")
    ev = [e for e in _events(path) if e.get("event") == "phase"]
    if not ev:
        raise PSSError(f"'{path}' holds no phase events")
    by = lambda p: [e for e in ev if e["phase"] == p]  # noqa: E731
    infer = sum(e["dt"] for e in by("INFER"))
    motion = sum(e["motion_s"] for e in by("EXECUTE"))
    settle = sum(e["settle_s"] for e in by("EXECUTE"))
    observe = sum(e["dt"] for e in by("OBSERVE")) + sum(e.get("dt", 0.0) for e in by("LABEL"))
    resets = by("RESET")
    updates = by("UPDATE")
    reset_window = sum(e["dt"] for e in resets) + sum(e.get("barrier_wait_s", 0.0) for e in updates)
    # a resumed session is several attempts (each begins with RESUME); its wall time is the
    # sum of their spans (a real clock may restart between processes; a virtual one is restored)
    attempts: list[list[dict]] = [[]]
    for e in ev:
        if e["phase"] == "RESUME" and attempts[-1]:
            attempts.append([])
        attempts[-1].append(e)
    wall = sum(a[-1]["t"] - a[0]["t"] for a in attempts if a)
    interaction = infer + motion + settle + observe
    other = max(0.0, wall - interaction - reset_window)
    labels = by("LABEL")
    out = {
        "wall_s": wall,
        "interaction_s": interaction,
        "reset_and_learning_s": reset_window,
        "other_s": other,
        "interaction": {
            "motion_s": motion,
            "settling_s": settle,
            "inference_s": infer,
            "env_io_s": observe,
        },
        "episodes": sum(1 for e in labels if e.get("outcome") != "abort"),
        "aborted": sum(1 for e in labels if e.get("outcome") == "abort"),
        "successes": sum(1 for e in labels if e.get("outcome") == "success"),
        "queries": len(by("INFER")),
        "attempts": len(attempts),
        "resets": len(resets),
        "update_s_per_reset": [e.get("update_s", 0.0) for e in updates],
        "updates_per_reset": [e.get("updates", 0) for e in updates],
        "reset_s": [e["dt"] for e in resets],
        "barrier_wait_s": [e.get("barrier_wait_s", 0.0) for e in updates],
        "holds": [e.get("reason") for e in by("HOLD")],
        "stale_observations": len(by("STALE_OBS")),
    }
    u = np.asarray(out["update_s_per_reset"], float)
    out["mean_update_s_per_reset"] = float(u.mean()) if u.size else 0.0
    out["added_wait_s"] = float(np.sum(out["barrier_wait_s"]))
    out.update(_measured(Path(session_dir), out))
    dep = Path(session_dir) / "deploy" / "deploy.json"
    if dep.exists():
        out["deployment"] = json.loads(dep.read_text())
    return out


def _robot_record(session_dir: Path) -> dict:
    """The session's recorded ``pss robot train`` options (``config.json``'s ``robot``)."""
    try:
        rec = json.loads((session_dir / "config.json").read_text()).get("robot", {})
    except (OSError, json.JSONDecodeError):
        return {}
    return rec if isinstance(rec, dict) else {}


def _measured(session_dir: Path, prof: dict) -> dict:
    """The timing on the updates' measured durations (``updates.jsonl``; a session written
    before that file existed, or on a real clock, has measured = logged).

    - ``learning_s`` / ``learning_measured_s``: the resets' update time, logged and measured;
    - ``added_wait_measured_s``: what the robot would have waited on the measured durations:
      past each reset's end with overlap, the whole update without; on a real clock the
      barrier waits that really happened;
    - ``wall_measured_s``: the wall clock with that wait in place of the logged one."""
    rec = _robot_record(session_dir)
    overlap = bool(rec.get("overlap", True))
    virtual = bool(rec.get("virtual_clock", False))
    logged = np.asarray(prof["update_s_per_reset"], float)
    path = session_dir / "updates.jsonl"
    rows = [r for r in _events(path) if r.get("phase") == "UPDATE"] if path.exists() else []
    measured = np.asarray([r.get("measured_s", 0.0) for r in rows], float)
    source = "updates.jsonl"
    if len(measured) != len(logged):  # no (or a partial) record of the measured times
        measured, source = logged, "session.jsonl (no complete updates.jsonl)"
    reset = np.asarray(prof["reset_s"][: len(measured)], float)
    if virtual:
        wait = measured if not overlap else np.maximum(0.0, measured - reset)
        added = float(wait.sum())
    else:
        added = prof["added_wait_s"]
    return {
        "overlap": overlap,
        "clock": "virtual" if virtual else "real",
        "reset_total_s": float(np.sum(prof["reset_s"])),
        "learning_s": float(logged.sum()),
        "learning_measured_s": float(measured.sum()),
        "measured_update_s_per_reset": measured.tolist(),
        "measured_from": source,
        "added_wait_measured_s": added,
        "wall_measured_s": prof["wall_s"] - prof["added_wait_s"] + added,
    }


COMPARED = (
    ("total session time (s)", "wall_measured_s"),
    ("online interaction (s)", "interaction_s"),
    ("operator resets (s)", "reset_total_s"),
    ("learning, measured (s)", "learning_measured_s"),
    ("added wait, measured (s)", "added_wait_measured_s"),
)
"""The rows of the overlap comparison: (label, timing-profile key)."""


def _seed(session_dir: Path) -> int:
    rec = _robot_record(session_dir)
    if "seed" not in rec:
        raise PSSError(f"'{session_dir}/config.json' records no session seed to pair by")
    return int(rec["seed"])


def compare_timing(sessions: list[Path], controls: list[Path]) -> dict:
    """Sessions with overlap against the overlap-disabled control, paired by seed: per seed
    each arm's :data:`COMPARED` values and their difference (control - overlap), and over the
    seeds the mean difference with its paired Student-t 95 % interval and p (n = pairs)."""
    from pss.utils.stats import paired_t

    arms: dict[str, dict[int, dict]] = {"overlap": {}, "no_overlap": {}}
    for name, dirs, want in (("overlap", sessions, True), ("no_overlap", controls, False)):
        for d in dirs:
            prof = timing_profile(d)
            if prof["clock"] == "virtual" and prof["measured_from"] != "updates.jsonl":
                raise PSSError(
                    f"session '{d}' has no complete updates.jsonl: its updates' measured "
                    "durations, which the comparison needs, were not recorded"
                )
            if prof["overlap"] != want:
                raise PSSError(
                    f"session '{d}' was trained with{'' if prof['overlap'] else ' --no'} "
                    f"overlap, but is given as {'a control' if not want else 'a session'}; "
                    "pass sessions first and --no-overlap ones after --control"
                )
            seed = _seed(Path(d))
            if seed in arms[name]:
                raise PSSError(f"two {name} sessions have seed {seed}: give one per seed")
            arms[name][seed] = {k: prof[k] for _, k in COMPARED} | {"dir": str(d)}
    seeds = sorted(set(arms["overlap"]) & set(arms["no_overlap"]))
    if not seeds:
        raise PSSError(
            f"no seed has both arms: sessions {sorted(arms['overlap'])}, controls "
            f"{sorted(arms['no_overlap'])}"
        )
    rows = []
    for label, key in COMPARED:
        # to the microsecond: two equal durations read off clocks at different times differ in
        # their last bits, which a t-test over a few seeds would call significant
        d = [round(arms["no_overlap"][s][key] - arms["overlap"][s][key], 6) for s in seeds]
        m, lo, hi, p = paired_t(d)
        rows.append(
            {
                "quantity": label,
                "key": key,
                "overlap_mean": float(np.mean([arms["overlap"][s][key] for s in seeds])),
                "no_overlap_mean": float(np.mean([arms["no_overlap"][s][key] for s in seeds])),
                "difference": m,
                "ci_low": lo,
                "ci_high": hi,
                "p": p,
                "per_seed_difference": d,
            }
        )
    return {
        "seeds": seeds,
        "n": len(seeds),
        "interval": "paired Student-t 95 % over seeds (control - overlap)",
        "sessions": {k: {str(s): v for s, v in a.items() if s in seeds} for k, a in arms.items()},
        "rows": rows,
        "unpaired_seeds": sorted(set(arms["overlap"]) ^ set(arms["no_overlap"])),
    }


def comparison_markdown(cmp: dict) -> str:
    """The comparison as a markdown table (seconds; the interval and n named)."""

    def f(x: float) -> str:
        return "n/a" if not np.isfinite(x) else f"{x:,.1f}"

    n = cmp["n"]
    lines = [
        f"Overlap vs overlap-disabled control, {n} session seed{'s' if n != 1 else ''} "
        f"({', '.join(map(str, cmp['seeds']))}) per arm, paired by seed; difference = "
        f"no overlap - overlap, paired Student-t 95 % interval over seeds (n = {n}); learning "
        "time as measured:",
        "",
        "| quantity | with overlap (mean) | no overlap (mean) | difference | 95% CI | p |",
        "|---|---|---|---|---|---|",
    ]
    for r in cmp["rows"]:
        p = "n/a" if not np.isfinite(r["p"]) else f"{r['p']:.3g}"
        lines.append(
            f"| {r['quantity']} | {f(r['overlap_mean'])} | {f(r['no_overlap_mean'])} | "
            f"{r['difference']:+,.1f} | [{f(r['ci_low'])}, {f(r['ci_high'])}] | {p} |"
        )
    return "\n".join(lines) + "\n"


def _title(session_dir: Path, prof: dict) -> str:
    """ "<task>: <policy> on the <family> base, <n> episodes" from the session's config."""
    cfg = Path(session_dir) / "config.json"
    try:
        t = json.loads(cfg.read_text())["train"]
        policy = f"SAC + PSS (k = {t['k']})" if t["mode"] == "pss" else "SAC, full latent"
        return (
            f"{t['task']}: {policy} on the {t['family']} base, {prof['episodes']} training episodes"
        )
    except (OSError, KeyError, TypeError, json.JSONDecodeError):
        return f"robot session, {prof['episodes']} training episodes"


def plot_timing(prof: dict, path: Path, title: str = "") -> None:
    """Three panels: where the session's time went (hours), the SAC update time of every reset
    that learned against the reset's duration (seconds), and the deployment's aggregation
    (its ESS where predictions were combined; its latencies and dropped points where not)."""
    from pss.utils.figures import PALETTE, pyplot, save

    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13.5, 4.2))
    ax = axes[0]
    h = 1 / 3600
    wall = [
        ("online interaction", prof["interaction_s"], PALETTE[0]),
        ("reset + learning", prof["reset_and_learning_s"], PALETTE[2]),
        ("other", prof["other_s"], "#BBBBBB"),
    ]
    inter = prof["interaction"]
    parts = [
        ("motion", inter["motion_s"], PALETTE[5]),
        ("settling", inter["settling_s"], PALETTE[4]),
        ("inference", inter["inference_s"], PALETTE[3]),
        ("env / I/O", inter["env_io_s"], "#999999"),
    ]
    for row, items in ((1, wall), (0, parts)):
        left = 0.0
        for name, v, c in items:
            if v <= 0:
                continue  # no empty legend entries
            ax.barh([row], [v * h], left=[left * h], color=c, label=f"{name}: {v * h:.2f} h")
            left += v
    ax.set_yticks([0, 1], ["interaction", "wall clock"])
    ax.set_xlabel("hours")
    ax.legend(fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.17), ncol=2)
    ax.set_title("where the session's time went (hours)")
    ax = axes[1]
    u = np.asarray(prof["update_s_per_reset"], float)
    n = np.asarray(prof["updates_per_reset"], float)
    r = np.asarray(prof["reset_s"][: len(u)], float)
    learned = np.flatnonzero(n[: len(u)] > 0)  # warm-up resets owe nothing: left out
    if learned.size:
        ax.plot(learned, r[learned], ".", ms=3, color=PALETTE[2], label="reset duration (s)")
        ax.plot(
            learned,
            u[learned],
            ".",
            ms=3,
            color=PALETTE[1],
            label=f"SAC update time (s), mean {u[learned].mean() * 1e3:.0f} ms",
        )
        ax.set_yscale("log")
        ax.legend(fontsize=7)
        ax.set_xlabel("reset (only those that learned)")
        ax.set_ylabel("seconds")
    else:
        ax.text(0.5, 0.5, "no reset learned (warm-up only)", ha="center", va="center")
        ax.set_axis_off()
    ax.set_title(f"learning hides in the reset (added wait {prof['added_wait_s']:.1f} s)")
    ax = axes[2]
    dep = prof.get("deployment")
    if not dep:
        ax.text(
            0.5, 0.5, "no deployment in this session\n(pss robot deploy)", ha="center", va="center"
        )
        ax.set_axis_off()
    elif dep.get("mean_ess", 1.0) > 1.0 + 1e-6 and dep.get("ess_hist"):
        hh = dep["ess_hist"]
        ax.bar(
            hh["edges"][:-1],
            hh["counts"],
            width=np.diff(hh["edges"]),
            align="edge",
            color=PALETTE[0],
        )
        ax.set_xlabel("effective sample size of the aggregation weights")
        ax.set_ylabel("commands")
        ax.set_title(
            f"deployment: {dep['commands']:,} commands, mean ESS {dep['mean_ess']:.2f}, "
            f"{dep['idle_gaps']} idle gaps"
        )
    else:
        lat = dep.get("latency_hist") or {}
        if lat:
            ax.bar(
                lat["edges"][:-1],
                lat["counts"],
                width=np.diff(lat["edges"]),
                align="edge",
                color=PALETTE[3],
            )
            ax.set_xlabel("query latency (s)")
            ax.set_ylabel("queries")
        ax.set_title(
            f"deployment: aggregation never combined predictions (ESS 1);\n"
            f"{dep.get('passed_points', 0):,} late points dropped, {dep['idle_gaps']} idle gaps, "
            f"{dep.get('episodes_without_motion', 0)} episodes never moved",
            fontsize=8,
        )
    fig.suptitle(title, fontsize=10)
    save(fig, path)


def run_robot_report(args: RobotReportArgs) -> dict:
    """Each session's timing profile (in --out with one session, else in its folder); with
    --control also the overlap comparison. Returns the first session's profile."""
    dirs = [Path(d) for d in args.session_dir]
    if not dirs:
        raise PSSError("field 'session_dir' needs at least one session folder")
    profiles = []
    for d in [*dirs, *args.control]:
        out = check_output_dir(
            args.out if args.out and len(dirs) == 1 and not args.control else d, "out"
        )
        prof = timing_profile(d)
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "timing.json", prof)
        plot_timing(prof, out / "timing.png", _title(Path(d), prof))
        profiles.append(prof)
    if args.control:
        cmp = compare_timing(dirs, list(args.control))
        out = check_output_dir(args.out or dirs[0].parent, "out")
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "timing_comparison.json", cmp)
        (out / "timing_comparison.md").write_text(comparison_markdown(cmp))
        profiles[0] = profiles[0] | {"comparison": cmp, "comparison_dir": str(out)}
    return profiles[0]
