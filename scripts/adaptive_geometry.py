"""Does one global basis fit every state? The per-state geometry of a trained run's basis
(docs/adaptive.md): over fresh probe states of the frozen base and over the states the run
visited last (its replay), each state's response energy in its own top-k subspace, in the run's
global basis, and the principal angles between the two (``pss.steering.geometry``).

    python scripts/adaptive_geometry.py RUN_DIR --out docs/adaptive/NAME [--states 256]
    python scripts/adaptive_geometry.py --table docs/adaptive/*/geometry.json > docs/adaptive/geometry.md

RUN_DIR is a `pss train` run folder or a `pss robot train` session folder: its config names the
base, ``basis.npz`` is the basis it steered with, and ``checkpoints/replay-*.npz`` holds what it
visited (the last ``--states`` rows are the late states). Writes ``geometry.json`` (quartiles
per state set) and ``geometry.png`` (the distributions) in --out.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch


def late_states(run: Path, n: int) -> np.ndarray:
    """The last ``n`` observations the run stored (its newest replay file, in time order)."""
    from pss.utils.common import load_npz

    files = sorted((run / "checkpoints").glob("replay-*.npz"))
    if not files:
        sys.exit(f"{run}/checkpoints holds no replay-*.npz: the run's visited states are gone")
    z = load_npz(files[-1], "replay", ("obs", "size", "ptr", "capacity"))
    size, ptr, cap = int(z["size"]), int(z["ptr"]), int(z["capacity"])
    obs = np.asarray(z["obs"])
    # rows in time order: a full ring buffer starts at ptr
    order = np.arange(size) if size < cap else (np.arange(size) + ptr) % cap
    return obs[order[-n:]].astype(np.float32)


def measure(run: Path, out: Path, n: int, seed: int) -> dict:
    from pss.learning.build import load_base
    from pss.learning.run_folder import load_run_config
    from pss.steering.basis import SteeringBasis
    from pss.steering.geometry import per_state_geometry
    from pss.steering.measure import probe_states
    from pss.steering.probe import response_matrices

    torch.set_num_threads(1)
    cfg = load_run_config(run)
    gen, _ = load_base(cfg, torch.device("cpu"))
    basis = SteeringBasis.load(run / "basis.npz")
    sets = {
        "probe states (fresh rollouts of the frozen base)": probe_states(
            gen, cfg.task, n, seed=seed
        ),
        "late states (the run's last visited)": late_states(run, n),
    }
    rng = np.random.default_rng(seed)
    result = {
        "run": str(run),
        "task": cfg.task,
        "family": cfg.family,
        "k": int(basis.k),
        "D": int(basis.dim),
        "delta": float(cfg.probe_delta),
        "sets": {},
    }
    geos = {}
    for name, states in sets.items():
        w = rng.standard_normal((len(states), gen.noise_dim)).astype(np.float32)
        R = response_matrices(gen, states, w, cfg.probe_delta)
        geos[name] = per_state_geometry(R, basis.Vk)
        result["sets"][name] = geos[name].summary()
    gen.close()
    out.mkdir(parents=True, exist_ok=True)
    (out / "geometry.json").write_text(json.dumps(result, indent=2) + "\n")
    plot(geos, result, out / "geometry.png")
    return result


def plot(geos: dict, result: dict, path: Path) -> None:
    from pss.utils.figures import PALETTE, pyplot, save

    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13.5, 3.8))
    for c, (name, g) in enumerate(geos.items()):
        kw = dict(histtype="step", lw=1.6, color=PALETTE[c], label=name.split(" (")[0])
        axes[0].hist(g.energy_global, bins=30, range=(0, 1), **kw)
        axes[1].hist(g.energy_own - g.energy_global, bins=30, range=(0, 1), **kw)
        axes[2].hist(g.angles[:, -1], bins=30, range=(0, 90), **kw)
    axes[0].set_xlabel("response energy in the global basis, per state")
    axes[1].set_xlabel("own top-k minus global, per state")
    axes[2].set_xlabel("largest principal angle to the global basis (degrees)")
    for ax in axes:
        ax.set_ylabel("states")
    axes[0].legend(fontsize=7)
    fig.suptitle(
        f"{result['task']} ({result['family']}, D = {result['D']}, k = {result['k']}): "
        "how one global basis fits each state",
        fontsize=10,
    )
    save(fig, path)


def table(paths: list[Path]) -> str:
    """The markdown table of docs/adaptive.md from ``geometry.json`` files: medians with the
    interquartile range over the states of each set."""

    def cell(q: list[float], nd: int = 2) -> str:
        return f"{q[1]:.{nd}f} [{q[0]:.{nd}f}, {q[2]:.{nd}f}]"

    rows = [
        "Median [interquartile range] over the states of each set; energy shares of the state's "
        "response energy tr(C_j), angles in degrees (pss.steering.geometry):",
        "",
        "| base | run | states | own top-k energy | global basis energy | gap (own − global) | "
        "largest principal angle | mean principal angle |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for p in paths:
        r = json.loads(Path(p).read_text())
        run = r["run"]
        for anchor in ("docs/campaign/", "runs/"):  # the folder as the repository names it
            if anchor in run:
                run = anchor + run.split(anchor, 1)[1]
                break
        r["run"] = run
        for name, s in r["sets"].items():
            rows.append(
                f"| {r['task']}, {r['family']}, D = {r['D']}, k = {r['k']} | `{r['run']}` | "
                f"{s['states']} {name} | {cell(s['energy_own_quartiles'])} | "
                f"{cell(s['energy_global_quartiles'])} | {cell(s['gap_quartiles'])} | "
                f"{cell(s['largest_angle_deg_quartiles'], 0)} | "
                f"{cell(s['mean_angle_deg_quartiles'], 0)} |"
            )
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--table":
        sys.stdout.write(table([Path(p) for p in sys.argv[2:]]))
        sys.exit(0)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--states", type=int, default=256, help="states per set (probe and late)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    print(json.dumps(measure(a.run_dir, a.out, a.states, a.seed), indent=2))
