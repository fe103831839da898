"""Named training presets: every task x {diffusion, flow} x {full, pss} at the paper's settings,
and a CPU-scale variant of each (suffix ``-cpu``).

Paper settings (docs/presets.md): 4 training envs; SAC lr 3e-4 (actor, critics, temperature),
batch 256, tau 0.005; gamma 0.99 (Square 0.999); the paper's "updates per transition" 30 (Lift) /
20 (others) as DSRL ran them: gradient steps per *vector* step of 4 envs (DSRL's ``utd``; 7.5 / 5
per collected transition; ``--updates-per-transition`` gives the literal reading, 4x the updates);
k = 8; DSRL's defaults for what the paper leaves open (3 x 2048 LayerNorm + Tanh networks,
initial temperature 1, target entropy 0, warm-up with prior noise, latent bound 1.5, and 1 for
Flow-Square PSS, and DSRL's episode rule: training episodes do not end on success, so the
reward stays at 0 while success holds); 200-episode evaluations (which do end at the first
success) every 48k env steps (Lift, Can) or 64k (Square). The
paper does not state its total budgets; ours follow its curves' horizons as described in the
text: 2M env steps for Lift and Can, 4M for Square and for Flow-Lift (reported at 2M).

CPU-scale variants (``<preset>-cpu``) differ only in what a 2-core machine can afford, and say so:
networks 256 x 3 (LayerNorm + Tanh), 8 gradient steps per vector step (2 per transition: the
update count the CPU studies measured, kept when the unit was made DSRL's), 1500 warm-up vector
steps kept, budget 150k env steps, an evaluation of 100 episodes every 25k env steps; and the
fix of the Can collapse (docs/robomimic.md): latent bound 1.0 and a target entropy of +1/2 nat per
action dimension (+k/2 = +4 for PSS, +D/2 for the full latent), in place of 1.5 and 0. The paper
presets keep 1.5 and 0.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from pss.errors import PSSError
from pss.learning.config import TrainConfig
from pss.rl.sac import SACConfig

ROBOMIMIC = {"lift": "robomimic-lift", "can": "robomimic-can", "square": "robomimic-square"}


def paper_preset(family: str, task: str, mode: str) -> TrainConfig:
    """The paper's configuration for one (generator, task, condition)."""
    square = task == "square"
    sac = SACConfig(hidden=(2048, 2048, 2048), gamma=0.999 if square else 0.99)
    bound = 1.0 if (family == "flow" and square and mode == "pss") else 1.5
    budget = 4_000_000 if square or (family == "flow" and task == "lift") else 2_000_000
    return TrainConfig(
        task=ROBOMIMIC[task],
        family=family,
        mode=mode,
        k=8,
        bound=bound,
        n_envs=4,  # type: ignore[arg-type]
        total_env_steps=budget,
        eval_every=64_000 if square else 48_000,
        eval_episodes=200,
        updates_per_vector_step=30.0 if task == "lift" else 20.0,
        sac=sac,
        warmup_steps=1500,
        end_on_success=False,
        name=f"{family}-{task}-{mode}",
    )


CPU_FIX_BOUND = 1.0
CPU_FIX_TARGET_ENTROPY_PER_DIM = 0.5
"""The -cpu presets' fix of the Can collapse (docs/robomimic.md, ``can-flow-diagnosis``): at 24k
env steps on flow Can PSS seed 0, bound 1.0 with target entropy +k/2 ended at 0.88 against the
paper settings' 0.60 (final window +0.28 [+0.11, +0.43], Newcombe 95 %, 50 episodes each)."""


def cpu_variant(cfg: TrainConfig) -> TrainConfig:
    """The CPU-scale version of a preset (see the module docstring for every difference)."""
    return dataclasses.replace(
        cfg,
        bound=CPU_FIX_BOUND,
        sac=dataclasses.replace(
            cfg.sac,
            hidden=(256, 256, 256),
            target_entropy=None,
            target_entropy_per_dim=CPU_FIX_TARGET_ENTROPY_PER_DIM,
        ),
        updates_per_vector_step=8.0,
        total_env_steps=150_000,
        eval_every=25_000,
        eval_episodes=100,
        name=cfg.name + "-cpu",
    )


def fetch_preset(family: str, mode: str) -> TrainConfig:
    """Fetch pick-and-place (the built-in bases; D = 16): a CPU-native setting, no paper analogue.

    The settings of `make demo` (docs/demo_study.md holds the runs behind them): DSRL's recipe at
    CPU scale: 256 x 3 LayerNorm + Tanh networks, alpha0 = 1, target entropy 0, 4 envs, 8 gradient
    steps per vector step (2 per transition), 300 warm-up vector steps with prior noise, bound 1.5, k = 8, -1 per step
    reward shift, and DSRL's episode rule (training episodes do not end on success: with them
    ending, alpha * entropy exceeded the -4 per-query penalty early and the actor learned to
    avoid success, 0.46 -> 0.02); 100-episode evaluations every 10k env steps over 30k env steps.
    """
    return TrainConfig(
        task="fetch-pick-place",
        family=family,  # type: ignore[arg-type]
        mode=mode,  # type: ignore[arg-type]
        k=8,
        bound=1.5,
        n_envs=4,
        total_env_steps=30_000,
        eval_every=10_000,
        eval_episodes=100,
        updates_per_vector_step=8.0,
        warmup_steps=300,
        end_on_success=False,
        sac=SACConfig(hidden=(256, 256, 256), gamma=0.99),
        name=f"{family}-fetch-pick-place-{mode}",
    )


def fetch_camera_preset(family: str, mode: str) -> TrainConfig:
    """Pixel SAC on the built-in (state) Fetch base: ``fetch_preset``'s recipe, with SAC
    observing the state and the 64 x 64 frames of ``external_camera_0`` through its image
    encoder (docs/visual.md). The base still reads the state: what this measures is the pixel
    learner, not a visual base."""
    cfg = fetch_preset(family, mode)
    return dataclasses.replace(
        cfg,
        camera="external_camera_0",
        image_size=64,
        replay_capacity=100_000,  # 1.25 frames of 12 KiB a transition: about 1.6 GB at most
        name=f"{family}-fetch-pick-place-camera-{mode}",
    )


def fetch_visual_preset(family: str, mode: str) -> TrainConfig:
    """The built-in visual Fetch base (64 x 64 frames of ``external_camera_0`` and the robot's
    proprioception and goal; docs/visual.md), steered with ``fetch_preset``'s recipe. SAC
    observes the state and the base's frozen image features of each frame (``sac_image_encoder
    = "base"``: encoded once per frame, stored in the replay, updates at state speed)."""
    cfg = fetch_preset(family, mode)
    return dataclasses.replace(
        cfg,
        visual_base=True,
        sac_image_encoder="base",
        name=f"{family}-fetch-pick-place-visual-{mode}",
    )


def _registry() -> dict[str, tuple[str, Callable[[], TrainConfig]]]:
    reg: dict[str, tuple[str, Callable[[], TrainConfig]]] = {}
    for family in ("diffusion", "flow"):
        for task in ROBOMIMIC:
            for mode in ("pss", "full"):
                what = "PSS k=8" if mode == "pss" else "full latent (DSRL)"
                name = f"{family}-{task}-{mode}"
                reg[name] = (
                    f"{family.title()} {task.title()}, {what}: the paper's settings ({30 if task == 'lift' else 20} gradient steps per vector step of 4 envs).",
                    lambda f=family, t=task, m=mode: paper_preset(f, t, m),
                )
                reg[name + "-cpu"] = (
                    f"{family.title()} {task.title()}, {what}: CPU scale (256x3, 8 gradient steps per vector step, 150k env steps, bound 1.0, target entropy +1/2 per dimension).",
                    lambda f=family, t=task, m=mode: cpu_variant(paper_preset(f, t, m)),
                )
        for mode in ("pss", "full"):
            what = "PSS k=8" if mode == "pss" else "full latent (DSRL)"
            reg[f"{family}-fetch-pick-place-{mode}"] = (
                f"{family.title()} Fetch pick-and-place (built-in base), {what}: CPU-native settings.",
                lambda f=family, m=mode: fetch_preset(f, m),
            )
            reg[f"{family}-fetch-pick-place-camera-{mode}"] = (
                f"{family.title()} Fetch pick-and-place (built-in state base), {what}, pixel SAC: "
                "SAC sees the state and 64x64 frames of external_camera_0.",
                lambda f=family, m=mode: fetch_camera_preset(f, m),
            )
        for mode in ("pss", "full"):
            what = "PSS k=8" if mode == "pss" else "full latent (DSRL)"
            reg[f"{family}-fetch-pick-place-visual-{mode}"] = (
                f"{family.title()} Fetch pick-and-place, the built-in visual base (64x64 frames "
                f"of external_camera_0 and proprioception), {what}: SAC sees the state and the "
                "base's frozen image features.",
                lambda f=family, m=mode: fetch_visual_preset(f, m),
            )
    return reg


PRESETS = _registry()


def preset(name: str) -> TrainConfig:
    """A fresh :class:`TrainConfig` of the named preset."""
    if name not in PRESETS:
        raise PSSError(f"unknown preset '{name}'; known presets: {', '.join(PRESETS)}")
    return PRESETS[name][1]()


def preset_union() -> Any:
    """``pss train``'s CLI type: one tyro subcommand per preset, its fields defaulting to it."""
    from typing import Annotated, Union

    import tyro

    return Union[  # noqa: UP007
        tuple(
            Annotated[TrainConfig, tyro.conf.subcommand(name, default=f(), description=doc)]
            for name, (doc, f) in PRESETS.items()
        )
    ]
