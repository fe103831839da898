"""Named sweeps as code, like the presets: which runs make up each experiment of the paper.

A sweep is a list of :class:`SweepRun` entries (a preset plus field overrides) crossed with
seeds. ``paper-*`` sweeps are the paper's experiments at its own scale (docs/presets.md);
``fetch-*`` and ``can-main`` are the same designs at a stated CPU scale; ``fetch-smoke`` is a
seconds-long sweep for tests and for trying the machinery.

CPU scale (``fetch-*``): the built-in Fetch pick-and-place diffusion base, preset
``diffusion-fetch-pick-place-*`` (256 x 3 LayerNorm + Tanh, 8 gradient steps per vector step,
4 envs), 30k env steps per run with a 100-episode evaluation every 3k (11 points per curve, so
the final-five window, stable-80 and late-training spread mean something), plus the frozen base
on the first evaluation's episodes; ``fetch-main`` runs 10 seeds, ``fetch-basis`` and ``fetch-k``
5. ``fetch-timelimit`` is ``fetch-main`` with DSRL's time-limit rule. ``fetch-visual`` (3 seeds)
and ``fetch-visual-flow`` steer the built-in visual Fetch bases (``diffusion-fetch-pick-place-visual-*``, every frame
rendered) with 4 evaluations of 100 episodes, see ``_FETCH_VISUAL``. ``can-main``: presets
``diffusion-can-{pss,full}-cpu`` (150k env steps) with a 100-episode evaluation every 15k (11
points); ``can-cpu`` the same pair at the smallest size that keeps 9 evaluations of 50 episodes
(24k env steps, 300 warm-up vector steps; about 2.7 h per run here, see ``_CAN_CPU``), and
``can-flow-cpu`` the same on the shipped Can flow base. ``can-confirm``, ``can-flow-confirm``
and ``lift-confirm`` (diffusion Lift) confirm the ``-cpu`` fix at 96k env steps on fresh seeds
10-12, see ``_CAN_CONFIRM``. ``fetch-adaptive`` compares the state-adaptive bases with the
global one (``_FETCH_ADAPTIVE``, 5 seeds). ``fetch-visual-encoder`` compares pixel SAC with SAC
on the visual base's features (3 seeds; its features arm is ``fetch-visual-flow``'s PSS run).
``can-adaptive`` is the re-probed basis against the global one on diffusion Can, whose global
arm is ``can-confirm``'s PSS run.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from pss.errors import PSSError
from pss.learning.config import TrainConfig
from pss.learning.presets import preset
from pss.utils.common import dumps


@dataclass(frozen=True)
class SweepRun:
    """One cell of a sweep: a preset and the fields it overrides (``sac`` as a nested dict)."""

    name: str
    """Run name inside the sweep (the run folder is ``<name>-s<seed>``)."""
    preset: str
    overrides: dict[str, Any] = field(default_factory=dict)
    label: str = ""
    """How the report names this condition (default: the run name)."""


@dataclass(frozen=True)
class Sweep:
    name: str
    description: str
    runs: tuple[SweepRun, ...]
    kind: str
    """main (full vs PSS), basis (top / random / least), k (dimension sweep), ablation (one
    factor at a time from a baseline), adaptive (state-adaptive bases against the global one),
    encoder (how SAC reads a camera: its own pixel encoder or the base's features) or smoke."""
    seeds: tuple[int, ...] = (0,)
    """Default seeds (``pss sweep NAME --seeds ...`` overrides them)."""
    scale: str = "paper"
    """paper or cpu (what the report says next to its numbers)."""
    final_window: int | None = None
    """Final-window length the report uses for this sweep's runs (None: the report's
    ``--window``, the paper's last five)."""

    def configs(
        self, seeds: tuple[int, ...] | None = None
    ) -> list[tuple[str, SweepRun, int, TrainConfig]]:
        """``(run id, run, seed, config)`` for every run and seed, in a fixed order."""
        out = []
        for seed in seeds if seeds is not None else self.seeds:
            for run in self.runs:
                cfg = apply_overrides(preset(run.preset), {**run.overrides, "seed": seed})
                out.append((f"{run.name}-s{seed}", run, seed, cfg))
        return out

    def definition(self, seeds: tuple[int, ...]) -> dict[str, Any]:
        """What ``sweep.json`` records; two sweeps in one folder must agree on it."""
        return json.loads(
            dumps(
                {
                    "sweep": self.name,
                    "kind": self.kind,
                    "scale": self.scale,
                    "seeds": list(seeds),
                    "runs": [
                        {
                            "id": rid,
                            "name": run.name,
                            "label": run.label or run.name,
                            "preset": run.preset,
                            "seed": seed,
                            "overrides": run.overrides,
                            "train": {
                                k: v
                                for k, v in dataclasses.asdict(cfg).items()
                                if k not in ("run_dir", "progress")
                            },
                        }
                        for rid, run, seed, cfg in self.configs(seeds)
                    ],
                }
            )
        )


def apply_overrides(cfg: TrainConfig, overrides: dict[str, Any]) -> TrainConfig:
    """``cfg`` with ``overrides`` applied (``{"sac": {...}}`` merges into the SAC config)."""
    over = dict(overrides)
    sac = over.pop("sac", None)
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    bad = sorted(set(over) - known)
    if bad:
        raise PSSError(f"sweep overrides name unknown TrainConfig fields {bad}")
    if sac:
        cfg = dataclasses.replace(cfg, sac=dataclasses.replace(cfg.sac, **sac))
    return dataclasses.replace(cfg, **over)


# ------------------------------------------------------------------------------ definitions
_BEFORE_THE_FIX: dict[str, Any] = {
    "bound": 1.5,
    "sac": {"target_entropy": 0.0, "target_entropy_per_dim": None},
}
"""The -cpu presets as they were before they took the Can fix (bound 1.5, target entropy 0): the
sweeps run with them (``can-cpu``, ``can-flow-cpu``, ``can-flow-diagnosis``, ``can-main``) keep
the configuration their committed runs record."""


def _merge(*overrides: dict[str, Any]) -> dict[str, Any]:
    """Overrides merged left to right, ``sac`` merged key by key."""
    out: dict[str, Any] = {}
    for over in overrides:
        sac = {**out.get("sac", {}), **over.get("sac", {})}
        out = {**out, **over}
        if sac:
            out["sac"] = sac
    return out


_FETCH = {
    "total_env_steps": 30_000,
    "eval_every": 3_000,
    "eval_episodes": 100,
    "eval_base": True,
}
_FETCH_PSS = "diffusion-fetch-pick-place-pss"
_FETCH_VISUAL = {
    "total_env_steps": 30_000,
    "eval_every": 10_000,
    "eval_episodes": 100,
    "eval_base": True,
}
"""The visual presets' own schedule (4 evaluations of 100 episodes: every evaluation renders
its frames, so fewer than ``_FETCH``'s 11) with the frozen base's evaluation beside it."""
VISUAL_WINDOW = 2
"""The visual sweeps' final window: the last 2 of their 4 evaluations (20k and 30k env steps,
the run's last third, as can-confirm's 3 of 7); the report's default 5 is more than they have."""
_FETCH_ADAPTIVE = {
    **_FETCH,
    "base_horizon": 8,
    "warmup_steps": 150,
    "adapt_every": 5_000,
}
"""``fetch-adaptive`` (docs/adaptive.md): ``_FETCH``'s schedule on the shipped flow H = 8 Fetch
base, where the global basis captures the least of each state's response (a median 0.56 against
0.81 for the state's own top-8). Its chunks are twice as long, so 150 warm-up vector steps cover
the env steps (about 4,800) that the H = 4 preset's 300 do. Re-probes every 5,000 env steps
over the newest 256 replay states; 4 clusters of 256 probe states; the local basis at 2 noise
draws by finite differences (the variants' defaults)."""
_CAN_CPU = {
    "total_env_steps": 24_000,
    "eval_every": 3_000,
    "eval_episodes": 50,
    "eval_base": True,
    "warmup_steps": 300,
}
"""Can at CPU scale: 24k env steps, 9 evaluations of 50 episodes (plus the frozen base's), and
the Fetch preset's 300 warm-up vector steps (the CPU preset's 1,500 would spend a quarter of the
budget on prior noise). Evaluation dominates the cost: a Can env step is 25 OSC-controlled
physics steps in robosuite 1.5.2. Measured on seed 0's pair, run side by side on this machine's
2 cores: the frozen base's 50-episode evaluation took 840 s and 855 s (13,443 env steps, 16 steps/s),
and training plus the 9 evaluations 8,958 s (full latent) and 8,812 s (PSS). A run is about
160k env steps (10 evaluations of ~13.5k plus 24k of training) and takes about 2.7 h, so the six
runs take about 8 h with two workers (the campaign's runs, begun before a sweep shared the
frozen base's evaluation between the runs of a seed, each evaluated it; a new sweep evaluates it
3 times, not 6: ``pss.experiments.base_eval``). The 3 h the campaign asked for is out of reach at 9
evaluations of 50 episodes: those evaluations alone are ~730k env steps, about 6 h of the
sweep."""


_CAN_DIAGNOSIS = {
    "total_env_steps": 24_000,
    "eval_every": 6_000,
    "eval_episodes": 25,
    "eval_base": True,
    "warmup_steps": 300,
    "log_every": 1_000,
}
"""The collapse of ``can-flow-cpu`` reproduced at its cheapest (docs/robomimic.md): its training
(24k env steps, 300 warm-up vector steps, the ``flow-can-pss-cpu`` learner) with evaluations four
times sparser and half as large (5 of 25 episodes, every 6k env steps), train/* lines every 1k.
Every run of seed 0 had risen by 9k-15k and fallen by 18k-24k in ``can-flow-cpu``."""

CAN_DIAGNOSIS_ABLATIONS: tuple[tuple[str, dict[str, Any], str], ...] = (
    ("baseline", {"eval_policy": "both"}, "the -cpu learner (mean-action evaluation beside)"),
    ("utd20", {"updates_per_vector_step": 20.0}, "the paper's 20 gradient steps per vector step"),
    (
        "fixed-alpha-0.3",
        {"sac": {"init_temperature": 0.3, "alpha_lr": 0.0}},
        "a fixed temperature 0.3 (the runs' alpha while they peaked)",
    ),
    (
        "target-entropy-plus-half-k",
        {"sac": {"target_entropy": 4.0}},
        "target entropy +k/2 = +4 (the committed runs peaked while the entropy was still 4.7-5.4)",
    ),
    ("bound1", {"bound": 1.0}, "latent bound 1.0"),
    ("critic-lr-1e-4", {"sac": {"critic_lr": 1e-4}}, "critic learning rate 1e-4"),
    ("target-entropy-half-k", {"sac": {"target_entropy": -4.0}}, "target entropy -k/2 = -4"),
    ("mlp512", {"sac": {"hidden": (512, 512, 512)}}, "512x3 networks"),
    ("warmup600", {"warmup_steps": 600}, "warm-up 600 vector steps (9.6k env steps)"),
    ("mlp1024", {"sac": {"hidden": (1024, 1024, 1024)}}, "1024x3 networks"),
)
"""One factor at a time from ``_CAN_DIAGNOSIS`` (name, overrides, what it changes)."""


_CAN_CONFIRM = {
    "total_env_steps": 96_000,
    "eval_every": 16_000,
    "eval_episodes": 20,
    "eval_base": True,
    "warmup_steps": 300,
    "log_every": 2_000,
}
"""The confirmation of the Can fix (docs/robomimic.md): the fixed -cpu presets at 96k env steps,
four times the diagnosis, with the diagnosis's 300 warm-up vector steps and 7 evaluations of 20
episodes (every 16k; a final window of three, 60 episodes); the seeds are fresh (10-12: the
diagnosis and the earlier sweeps used 0-2)."""


def _confirm(family: str, task: str = "can") -> Sweep:
    """The confirmation pair (PSS, full latent) of the -cpu fix on one RoboMimic task."""
    name = f"{task}-confirm" if family == "diffusion" else f"{task}-{family}-confirm"
    return Sweep(
        name,
        f"CPU scale: full latent vs PSS k = 8 on the shipped {task.title()} {family} base with "
        "the -cpu fix (bound 1.0, target entropy +1/2 per dimension), 96k env steps, 7 "
        "evaluations of 20 episodes, fresh seeds",
        tuple(
            SweepRun(
                m,
                f"{family}-{task}-{m}-cpu",
                _CAN_CONFIRM,
                label="PSS" if m == "pss" else "full latent",
            )
            for m in ("pss", "full")
        ),
        "main",
        seeds=(10, 11, 12),
        scale="cpu",
        final_window=3,  # of 7 evaluations: 64k, 80k and 96k
    )


def _can_diagnosis() -> Sweep:
    return Sweep(
        "can-flow-diagnosis",
        "The Can collapse at its cheapest (flow PSS, seed 0, 24k env steps, 5 evaluations of 25 "
        "episodes): the -cpu learner and one factor changed at a time",
        tuple(
            SweepRun(
                name, "flow-can-pss-cpu", _merge(_BEFORE_THE_FIX, _CAN_DIAGNOSIS, over), label=name
            )
            for name, over, _ in CAN_DIAGNOSIS_ABLATIONS
        ),
        "ablation",
        seeds=(0,),
        scale="cpu",
    )


def _paper_main() -> Sweep:
    runs = tuple(
        SweepRun(f"{f}-{t}-{m}", f"{f}-{t}-{m}", label=("PSS" if m == "pss" else "full latent"))
        for f in ("diffusion", "flow")
        for t in ("lift", "can", "square")
        for m in ("full", "pss")
    )
    return Sweep(
        "paper-main",
        "Table II: 6 generator/task pairs x {full latent, PSS k=8} at the paper's settings",
        runs,
        "main",
    )


def _smoke(name: str, steps: int, description: str) -> Sweep:
    """Full latent vs PSS with tiny networks (what the tests run)."""
    over = {
        "total_env_steps": steps,
        "eval_every": 80 if steps <= 160 else steps // 2,
        "eval_episodes": 4,
        "eval_n_envs": 2,
        "n_envs": 2,
        "warmup_steps": 5,
        "updates_per_vector_step": 1.0,
        "probe_n": 8,
        "log_every": 40,
        "replay_capacity": 5000,
        "sac": {"hidden": (16, 16), "batch_size": 16},
        "device": "cpu",
    }
    runs = (
        ("full", "diffusion-fetch-pick-place-full", "full latent"),
        ("pss-top-k8", _FETCH_PSS, "PSS"),
    )
    return Sweep(
        name,
        description,
        tuple(SweepRun(n, p, over, label=label) for n, p, label in runs),
        "smoke",
        scale="cpu",
    )


def _registry() -> dict[str, Sweep]:
    sq = "diffusion-square-pss"
    sweeps = [
        _paper_main(),
        Sweep(
            "paper-basis",
            "Table III (basis): Diffusion-Square, top / Haar-random / least at k = 8, 4e6 steps",
            tuple(
                SweepRun(f"{b}-k8", sq, {"basis": b}, label=b) for b in ("top", "random", "least")
            ),
            "basis",
        ),
        Sweep(
            "paper-k",
            "Table III (dimension): Diffusion-Square PSS, k in {2, 4, 8, 16, 28}, 4e6 steps",
            tuple(SweepRun(f"k{k}", sq, {"k": k}, label=f"k={k}") for k in (2, 4, 8, 16, 28)),
            "k",
        ),
        Sweep(
            "fetch-main",
            "CPU scale: full latent vs PSS k = 8 on the built-in Fetch diffusion base (30k env steps, 11 evaluations)",
            (
                SweepRun("full", "diffusion-fetch-pick-place-full", _FETCH, label="full latent"),
                SweepRun("pss-top-k8", _FETCH_PSS, _FETCH, label="PSS"),
            ),
            "main",
            seeds=tuple(range(10)),
            scale="cpu",
        ),
        Sweep(
            "fetch-basis",
            "CPU scale: top / Haar-random / least at k = 8 on the built-in Fetch diffusion base",
            tuple(
                SweepRun(f"pss-{b}-k8", _FETCH_PSS, {**_FETCH, "basis": b}, label=b)
                for b in ("top", "random", "least")
            ),
            "basis",
            seeds=tuple(range(5)),
            scale="cpu",
        ),
        Sweep(
            "fetch-k",
            "CPU scale: PSS k in {2, 4, 8, 16} (D = 16) on the built-in Fetch diffusion base",
            tuple(
                SweepRun(f"pss-top-k{k}", _FETCH_PSS, {**_FETCH, "k": k}, label=f"k={k}")
                for k in (2, 4, 8, 16)
            ),
            "k",
            seeds=tuple(range(5)),
            scale="cpu",
        ),
        Sweep(
            "can-main",
            "CPU scale: full latent vs PSS k = 8 on the shipped Can diffusion base (150k env steps, 11 evaluations)",
            tuple(
                SweepRun(
                    m,
                    f"diffusion-can-{m}-cpu",
                    _merge(_BEFORE_THE_FIX, {"eval_every": 15_000, "eval_base": True}),
                    label="PSS" if m == "pss" else "full latent",
                )
                for m in ("full", "pss")
            ),
            "main",
            seeds=(0, 1, 2),
            scale="cpu",
        ),
        Sweep(
            "can-cpu",
            "CPU scale: full latent vs PSS k = 8 on the shipped Can diffusion base (24k env steps, 9 evaluations of 50 episodes)",
            tuple(
                SweepRun(
                    m,
                    f"diffusion-can-{m}-cpu",
                    _merge(_BEFORE_THE_FIX, _CAN_CPU),
                    label="PSS" if m == "pss" else "full latent",
                )
                for m in ("full", "pss")
            ),
            "main",
            seeds=(0, 1, 2),
            scale="cpu",
        ),
        Sweep(
            "can-flow-cpu",
            "CPU scale: can-cpu on the shipped Can flow base (24k env steps, 9 evaluations of 50 episodes)",
            tuple(
                SweepRun(
                    m,
                    f"flow-can-{m}-cpu",
                    _merge(_BEFORE_THE_FIX, _CAN_CPU),
                    label="PSS" if m == "pss" else "full latent",
                )
                for m in ("full", "pss")
            ),
            "main",
            seeds=(0, 1, 2),
            scale="cpu",
        ),
        Sweep(
            "fetch-timelimit",
            "CPU scale: fetch-main with DSRL's time-limit rule (a time limit stored as a terminal)",
            (
                SweepRun(
                    "full-tlt",
                    "diffusion-fetch-pick-place-full",
                    {**_FETCH, "time_limit_terminal": True},
                    label="full latent (DSRL time limit)",
                ),
                SweepRun(
                    "pss-top-k8-tlt",
                    _FETCH_PSS,
                    {**_FETCH, "time_limit_terminal": True},
                    label="PSS (DSRL time limit)",
                ),
            ),
            "main",
            seeds=(0, 1, 2),
            scale="cpu",
        ),
        *(
            Sweep(
                name,
                f"CPU scale: full latent vs PSS k = 8 on the built-in visual Fetch {family} base "
                "(64x64 frames of external_camera_0 and proprioception), SAC on the state and "
                "the base's frozen image features; 30k env steps, 4 evaluations of 100 episodes",
                (
                    SweepRun(
                        "full",
                        f"{family}-fetch-pick-place-visual-full",
                        _FETCH_VISUAL,
                        label="full latent",
                    ),
                    SweepRun(
                        "pss-top-k8",
                        f"{family}-fetch-pick-place-visual-pss",
                        _FETCH_VISUAL,
                        label="PSS",
                    ),
                ),
                "main",
                seeds=(0, 1, 2),
                scale="cpu",
                final_window=VISUAL_WINDOW,
            )
            for name, family in (("fetch-visual", "diffusion"), ("fetch-visual-flow", "flow"))
        ),  # fmt: skip
        Sweep(
            "fetch-visual-encoder",
            "CPU scale: how SAC reads the frames of the built-in visual Fetch flow base, PSS k = "
            "8 on fetch-visual-flow's schedule: pixel SAC (its own encoder, trained by the "
            "critic, random shift) vs the base's frozen image features",
            (
                # the same run as fetch-visual-flow's PSS arm: a sweep beside it reuses that run
                SweepRun(
                    "pss-top-k8",
                    "flow-fetch-pick-place-visual-pss",
                    _FETCH_VISUAL,
                    label="base features",
                ),
                SweepRun(
                    "pss-top-k8-pixels",
                    "flow-fetch-pick-place-visual-pss",
                    {**_FETCH_VISUAL, "sac_image_encoder": "sac"},
                    label="pixels",
                ),
            ),
            "encoder",
            seeds=(0, 1, 2),
            scale="cpu",
            final_window=VISUAL_WINDOW,
        ),
        Sweep(
            "fetch-adaptive",
            "CPU scale: the global basis vs re-probed, clustered and local bases (PSS k = 8) on "
            "the shipped Fetch flow H = 8 base (D = 32), 30k env steps, 11 evaluations",
            tuple(
                SweepRun(
                    f"pss-{a}",
                    "flow-fetch-pick-place-pss",
                    {**_FETCH_ADAPTIVE, "adapt": a},
                    label=a,
                )
                for a in ("global", "reprobe", "cluster", "local")
            ),
            "adaptive",
            seeds=tuple(range(5)),
            scale="cpu",
        ),
        Sweep(
            "can-adaptive",
            "CPU scale: the global basis vs the re-probed one (PSS k = 8) on the shipped Can "
            "diffusion base with the -cpu fix, can-confirm's protocol (96k env steps, 7 "
            "evaluations of 20 episodes, seeds 10-12)",
            (
                # the global arm is can-confirm's PSS run: a sweep beside it reuses that run
                SweepRun("pss", "diffusion-can-pss-cpu", _CAN_CONFIRM, label="global"),
                SweepRun(
                    "pss-reprobe",
                    "diffusion-can-pss-cpu",
                    {**_CAN_CONFIRM, "adapt": "reprobe"},
                    label="reprobe",
                ),
            ),
            "adaptive",
            seeds=(10, 11, 12),
            scale="cpu",
            final_window=3,  # can-confirm's window: 64k, 80k and 96k
        ),
        _can_diagnosis(),
        _confirm("flow"),
        _confirm("diffusion"),
        _confirm("diffusion", "lift"),  # the Lift pair at Can's confirmation protocol
        _smoke(
            "fetch-smoke",
            160,
            "Seconds-long sweep for tests: full latent vs PSS, tiny networks, 160 env steps",
        ),
        _smoke(
            "fetch-smoke-long",
            4000,
            "The smoke sweep at 4,000 env steps: runs that outlast a test's kill-and-check window",
        ),
    ]
    return {s.name: s for s in sweeps}


SWEEPS = _registry()


def sweep(name: str) -> Sweep:
    if name not in SWEEPS:
        raise PSSError(f"unknown sweep '{name}'; known sweeps: {', '.join(SWEEPS)}")
    return SWEEPS[name]
