"""``pss demo`` (``make demo``): the whole PSS path on the built-in Fetch pick-and-place base.

1. evaluate the frozen base with prior noise (``eval_episodes`` episodes, seed S);
2. probe its response spectrum and build the top-k basis;
3. run PSS-SAC for ``budget`` env steps (preset ``<family>-fetch-pick-place-pss``);
4. evaluate the learned actor on the same episode seeds;
5. print a before/after table with Wilson 95 % intervals; the run folder holds spectrum.png,
   curve.png (with the frozen base as a dashed line), evals.csv and demo.json.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pss.experiments.evaluate import evaluate, evaluate_run, generator_policy
from pss.experiments.runner import train
from pss.learning.build import load_base
from pss.learning.presets import fetch_preset
from pss.utils.common import derive_seed, resolve_device, write_json
from pss.utils.fields import ranged
from pss.utils.figures import plot_curves


@dataclass
class DemoConfig:
    """Frozen-base evaluation, probe, PSS-SAC on the built-in Fetch base, evaluation, before/after table."""

    family: Literal["diffusion", "flow"] = "diffusion"
    """Which built-in base to steer."""
    mode: Literal["pss", "full"] = "pss"
    budget: ranged(int | None, ge=1) = None
    """Env steps of SAC (default: the preset's)."""
    k: ranged(int | None, ge=1) = None
    """Controlled directions (default: the preset's 8)."""
    eval_episodes: ranged(int, ge=1) = 200
    """Episodes of the before and after evaluations (same seeds)."""
    seed: int = 0
    run_dir: Path = Path("runs/demo")
    device: str = "cpu"
    progress: bool = True


def run_demo(cfg: DemoConfig) -> dict:
    t0 = time.time()
    tc = fetch_preset(cfg.family, cfg.mode)
    tc = dataclasses.replace(
        tc,
        seed=cfg.seed,
        run_dir=cfg.run_dir,
        device=cfg.device,
        progress=cfg.progress,
        total_env_steps=cfg.budget or tc.total_env_steps,
        k=cfg.k or tc.k,
    )
    gen, ck = load_base(tc, resolve_device(cfg.device))

    print(
        f"[1/4] frozen {cfg.family} base {ck.name}: {cfg.eval_episodes} episodes with prior noise"
    )
    episodes_seed = derive_seed(cfg.seed, "demo-episodes")  # the same starts before and after
    before = evaluate(
        tc.task,
        generator_policy(gen, derive_seed(cfg.seed, "demo-base-policy")),
        gen.horizon,
        gen.normalization,
        cfg.eval_episodes,
        4,
        seed=episodes_seed,
        progress=cfg.progress,
    )
    print(
        f"[2/4] probe + [3/4] {cfg.mode.upper()}-SAC for {tc.total_env_steps:,} env steps -> {cfg.run_dir}"
    )
    out = train(tc)
    print("[4/4] learned actor on the same episode seeds")
    after = evaluate_run(
        out,
        cfg.eval_episodes,
        4,
        seed=episodes_seed,
        device=cfg.device,
        progress=cfg.progress,
    )
    plot_curves(
        {f"{cfg.mode.upper()} k={tc.k}" if cfg.mode == "pss" else "full latent": out / "evals.csv"},
        out / "curve.png",
        baseline=before.success_rate,
        title=f"{cfg.family} Fetch pick-and-place",
    )
    from pss.learning.learner import load_run_checkpoint

    updates = int(load_run_checkpoint(out / "checkpoints" / "latest.pt")["sac"]["updates"])
    summary = {
        "sac_updates": updates,
        "before": before.to_dict(),
        "after": after,
        "improvement": after["success_rate"] - before.success_rate,
        "budget_env_steps": tc.total_env_steps,
        "seed": cfg.seed,
        "family": cfg.family,
        "mode": cfg.mode,
        "k": tc.k,
        "checkpoint": str(ck),
        "wall_s": time.time() - t0,
        "run_dir": str(out),
    }
    write_json(out / "demo.json", summary)
    from rich.console import Console
    from rich.table import Table

    t = Table(
        title=f"{cfg.family} base on fetch-pick-place, {cfg.eval_episodes} episodes each, seed {cfg.seed}"
    )
    for col in ("policy", "success", "95% Wilson CI", "mean length"):
        t.add_column(col)
    t.add_row(
        "frozen base (prior noise)",
        f"{before.success_rate:.3f}",
        f"[{before.ci_low:.3f}, {before.ci_high:.3f}]",
        f"{before.mean_length:.1f}",
    )
    label = f"SAC + PSS (k={tc.k})" if cfg.mode == "pss" else "SAC full latent"
    if updates == 0:  # the budget ended inside the warm-up: SAC never learned
        label = "untrained actor (0 SAC updates)"
        print(
            f"note: the budget ended inside the warm-up ({tc.warmup_steps} vector steps of prior "
            "noise): SAC never updated, so the second row is its untrained actor"
        )
    t.add_row(
        f"{label}, {tc.total_env_steps:,} env steps",
        f"{after['success_rate']:.3f}",
        f"[{after['ci_low']:.3f}, {after['ci_high']:.3f}]",
        f"{after['mean_length']:.1f}",
    )
    Console().print(t)
    print(
        f"change: {summary['improvement']:+.3f}; wall {summary['wall_s'] / 60:.1f} min; "
        f"figures: {out}/spectrum.png, {out}/curve.png"
    )
    return summary


def run_demo_command(cfg: DemoConfig) -> None:
    """``pss demo``."""
    run_demo(cfg)
