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
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a line cut by a kill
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
    t0, t1 = ev[0]["t"], ev[-1]["t"]
    wall = t1 - t0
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


def plot_timing(prof: dict, path: Path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 4.0), dpi=120)
    ax = axes[0]
    parts = [
        ("online interaction", prof["interaction_s"], "#0072B2"),
        ("reset + learning", prof["reset_and_learning_s"], "#009E73"),
        ("other", prof["other_s"], "#BBBBBB"),
    ]
    left = 0.0
    for name, v, c in parts:
        ax.barh([1], [v / 3600], left=[left / 3600], color=c, label=f"{name} {v / 3600:.2f} h")
        left += v
    inter = prof["interaction"]
    left = 0.0
    for (name, key), c in zip(
        (
            ("motion", "motion_s"),
            ("settling", "settling_s"),
            ("inference", "inference_s"),
            ("env / I/O", "env_io_s"),
        ),
        ("#56B4E9", "#E69F00", "#CC79A7", "#999999"),
        strict=True,
    ):
        ax.barh(
            [0],
            [inter[key] / 3600],
            left=[left / 3600],
            color=c,
            label=f"{name} {inter[key] / max(prof['interaction_s'], 1e-9):.0%}",
        )
        left += inter[key]
    ax.set_yticks([0, 1], ["interaction", "wall clock"])
    ax.set_xlabel("hours")
    ax.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2)
    ax.set_title("where the session's time went", fontsize=9)
    ax = axes[1]
    u = np.asarray(prof["update_s_per_reset"], float)
    r = np.asarray(prof["reset_s"][: len(u)], float)
    ax.plot(r, color="#009E73", lw=1, label="reset duration")
    ax.plot(
        u,
        color="#D55E00",
        lw=1,
        label=f"SAC update time (mean {u.mean() * 1e3 if u.size else 0:.0f} ms)",
    )
    ax.set_yscale("log")
    ax.set_xlabel("reset")
    ax.set_ylabel("seconds")
    ax.legend(fontsize=6)
    ax.set_title(
        f"learning hides in the reset (added wait {prof['added_wait_s']:.1f} s)", fontsize=9
    )
    ax = axes[2]
    dep = prof.get("deployment")
    if dep and dep.get("ess_hist"):
        h = dep["ess_hist"]
        ax.bar(
            h["edges"][:-1], h["counts"], width=np.diff(h["edges"]), align="edge", color="#0072B2"
        )
        ax.set_xlabel("effective sample size of the aggregation weights")
        ax.set_title(
            f"deployment: {dep['commands']} commands, {dep['idle_gaps']} idle gaps, {dep['passed_points']} late points dropped",
            fontsize=8,
        )
    else:
        ax.text(
            0.5,
            0.5,
            "no deployment in this session\n(pss robot deploy)",
            ha="center",
            va="center",
            fontsize=8,
        )
        ax.set_axis_off()
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run_robot_report(args: RobotReportArgs) -> dict:
    prof = timing_profile(args.session_dir)
    out = Path(args.out or args.session_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "timing.json", prof)
    plot_timing(prof, out / "timing.png", str(args.session_dir))
    return prof
