"""``pss robot report SESSION_DIR``: the paper's timing profile of a robot session.

From ``session.jsonl`` (phase events) it splits the wall clock into online interaction and the
concurrent reset-and-learning window, splits interaction into motion, settling, inference and
env/I/O (observing, labelling and the rest), and shows the SAC update time of every reset
against the reset's duration; from ``deploy.jsonl`` (if present) the aggregation statistics.
Writes ``timing.json`` and ``timing.png``.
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

    session_dir: tyro.conf.Positional[Path]
    """A `pss robot train` session folder (holds session.jsonl)."""
    out: Path | None = None
    """Output folder (default: the session folder)."""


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
    dep = Path(session_dir) / "deploy" / "deploy.json"
    if dep.exists():
        out["deployment"] = json.loads(dep.read_text())
    return out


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
    out = check_output_dir(args.out or args.session_dir, "out")
    prof = timing_profile(args.session_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "timing.json", prof)
    plot_timing(prof, out / "timing.png", _title(Path(args.session_dir), prof))
    return prof
