"""``pss train``: online SAC on the latent of a frozen generator (PSS or full latent).

Run folder (DESIGN.md)::

    config.json     resolved config, package version, git revision, checkpoint hash
    metrics.jsonl   one line per log event (train/*, eval/*, time/*)
    evals.csv       env_steps, success_rate, n_episodes, ci_low, ci_high, wall_s, mean_length
    basis.npz       the steering basis and spectrum (PSS), spectrum.json / spectrum.png
    checkpoints/    latest.pt (networks, optimizers, temperature, RNG states, counters),
                    replay.npz, best_actor.pt
    tb/             TensorBoard events
    curve.png       learning curve

Protocol (paper Sec. III-A, SPEC section 4): one RL step = one generator query for every worker;
up to H low-level actions execute, their rewards (plus ``reward_offset`` per executed step, times
``reward_scale``) are summed, gamma is applied once per query, and ``d`` is true only for real
termination. Env steps count executed low-level actions over all training workers. Warm-up
vector steps act with prior noise clipped to the bound; then ``updates_per_vector_step``
gradient steps follow every vector step (DSRL's ``utd``).

This module is the simulated loop around :class:`~pss.rl.learner.Learner`, in CleanRL's order:
act, step, final observation, store, update, log; evaluations and checkpoints on a schedule.

Resumption: a checkpoint is written right after every evaluation. At that point the training
episodes in flight are cut (their last transitions are stored without a terminal flag) and the
workers are reseeded from the checkpoint index, so a run killed at any moment and started again
with the same command continues exactly as if it had not been stopped (on the CPU).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

import pss
from pss.envs.vector import episode_ends, final_observations, make_vector_env
from pss.errors import PSSError
from pss.experiments.bases import load_frozen_base
from pss.experiments.evaluate import EvalResult, evaluate, generator_policy
from pss.experiments.plots import plot_curves, plot_spectrum
from pss.experiments.probe import run_probe
from pss.generators.policy import MLPGenerator
from pss.rl.learner import ActorPolicy, Learner, load_run_checkpoint
from pss.rl.sac import SAC, SACConfig
from pss.steering.basis import BasisKind, SteeringBasis, make_basis
from pss.steering.latent_env import LatentVectorEnv
from pss.tasks import task_spec
from pss.utils.checkpoint import atomic_torch_save, safe_torch_load
from pss.utils.common import (
    derive_seed,
    dumps,
    git_revision,
    progress_bar,
    read_json,
    resolve_device,
    write_json,
)

EVAL_FIELDS = [
    "env_steps",
    "success_rate",
    "n_episodes",
    "ci_low",
    "ci_high",
    "wall_s",
    "mean_length",
]


@dataclass
class TrainConfig:
    """Online SAC on the noise of a frozen generator. The defaults are the paper's Diffusion-Lift
    PSS (preset ``diffusion-lift-pss``: SPEC sections 4-5 and DSRL's defaults)."""

    task: str = "robomimic-lift"
    family: Literal["diffusion", "flow"] = "diffusion"
    """Generator family (selects the built-in base when --checkpoint is omitted)."""
    checkpoint: Path | None = None
    """Frozen generator (PSS or DPPO format); default: the built-in base of task/family."""
    normalization: Path | None = None
    """DPPO checkpoints: normalization.npz (default: next to the checkpoint)."""
    mode: Literal["pss", "full"] = "pss"
    """pss: SAC acts on z in R^k, complement resampled; full: SAC acts on w in R^D (DSRL)."""
    k: int = 8
    """Controlled directions (PSS)."""
    basis: BasisKind = "top"
    """top (leading response eigenvectors), random (Haar) or least."""
    basis_seed: int = 0
    basis_file: Path | None = None
    """Use this basis.npz instead of probing (must belong to the same checkpoint)."""
    probe_n: int = 64
    probe_delta: float = 0.05
    bound: float = 1.5
    """Latent action bound b: actions in [-b, b] (DSRL 1.5; the paper's Flow-Square PSS uses 1)."""
    n_envs: int = 4
    total_env_steps: int = 2_000_000
    eval_every: int = 48_000
    """Env steps between evaluations (48k Lift/Can, 64k Square); a checkpoint follows each."""
    eval_episodes: int = 200
    eval_n_envs: int = 4
    eval_at_start: bool = True
    eval_base: bool = False
    """Also evaluate the frozen base (prior noise) on the first evaluation's episode seeds and log
    it as eval/base_success_rate: the reference the curve should beat."""
    warmup_steps: int = 1500
    """Vector steps acting with prior noise (clipped to the bound) before SAC acts and learns."""
    updates_per_vector_step: float = 30.0
    """SAC gradient steps per *vector* step of n_envs transitions: DSRL's `utd`, which the paper
    reports as "updates per transition" (30 Lift, 20 otherwise; with 4 envs that is 7.5 / 5
    gradient steps per collected transition). Ignored when --updates-per-transition is set."""
    updates_per_transition: float | None = None
    """The paper's wording read literally: this many gradient steps per collected transition,
    i.e. x n_envs per vector step (4x DSRL's updates and learner time). Unset by default."""
    reward_offset: float = -1.0
    """Added to the reward of every executed low-level step (DSRL's success - 1)."""
    reward_scale: float = 1.0
    end_on_success: bool = False
    """End a training episode at its first success. False (DSRL/DPPO): episodes run to the time
    limit and the reward stays at 1 + reward_offset while success holds. Evaluation always ends
    at the first success."""
    sac: SACConfig = field(default_factory=SACConfig)
    replay_capacity: int = 1_000_000
    seed: int = 0
    device: str = "auto"
    threads: int = 1
    """torch CPU threads of the learner (1 is fastest on 2 cores next to the env workers)."""
    run_dir: Path | None = None
    """Run folder (default runs/<name>-s<seed>)."""
    name: str = "diffusion-lift-pss"
    log_every: int = 2000
    """Env steps between train/* log lines."""
    progress: bool = True
    estimate_only: bool = False
    """Print what the run will cost (updates, env steps, a time measured on this machine) and exit."""

    def validate(self) -> None:
        checks = [
            ("k", self.k >= 1, "an integer >= 1"),
            ("bound", self.bound > 0, "a positive number"),
            ("n_envs", self.n_envs >= 1, "an integer >= 1"),
            ("total_env_steps", self.total_env_steps >= 1, "an integer >= 1"),
            ("eval_every", self.eval_every >= 1, "an integer >= 1"),
            ("eval_episodes", self.eval_episodes >= 1, "an integer >= 1"),
            ("updates_per_vector_step", self.updates_per_vector_step >= 0, "a number >= 0"),
            (
                "updates_per_transition",
                self.updates_per_transition is None or self.updates_per_transition >= 0,
                "a number >= 0 (or unset)",
            ),
            ("warmup_steps", self.warmup_steps >= 0, "an integer >= 0"),
            ("probe_n", self.probe_n >= 1, "an integer >= 1"),
        ]
        for name, ok, expected in checks:
            if not ok:
                raise PSSError(f"field '{name}' must be {expected}, got {getattr(self, name)!r}")
        task_spec(self.task)

    @property
    def gradient_steps_per_vector_step(self) -> float:
        """What one vector step owes the learner, in either reading of the update ratio."""
        if self.updates_per_transition is not None:
            return self.updates_per_transition * self.n_envs
        return self.updates_per_vector_step

    def resolved_dir(self) -> Path:
        return (
            Path(self.run_dir)
            if self.run_dir is not None
            else Path("runs") / f"{self.name}-s{self.seed}"
        )


def survival_margin(cfg: TrainConfig, horizon: int, alpha: float, entropy: float) -> float:
    """Per-query penalty minus the entropy bonus entering the target (SPEC section 4).

    With a reward shifted by ``reward_offset`` per low-level step, ending an episode (on success)
    forfeits ``alpha * entropy`` per query that the backup would otherwise collect; when that
    exceeds the ``-reward_scale * reward_offset * horizon`` penalty of continuing, the actor
    learns to avoid success. A positive margin means no such "survival bonus". ``entropy`` is
    in the unit box, as SAC's log pi is.
    """
    penalty = -cfg.reward_scale * cfg.reward_offset * horizon
    return penalty - alpha * entropy * int(cfg.sac.backup_entropy)


def survival_warning(cfg: TrainConfig, horizon: int, alpha: float, entropy: float) -> str | None:
    """A warning when episodes end on success and the entropy bonus outweighs the per-query
    penalty (the actor would learn to avoid success); None when there is no such incentive."""
    if not cfg.end_on_success:
        return None
    m = survival_margin(cfg, horizon, alpha, entropy)
    if m >= 0:
        return None
    return (
        f"survival bonus: training episodes end on success and alpha * entropy "
        f"({alpha:.2f} x {entropy:.1f} nats) exceeds the per-query penalty "
        f"({-cfg.reward_scale * cfg.reward_offset * horizon:.1f}) by {-m:.1f}: the actor may learn "
        "to avoid success (SPEC section 4); use --no-end-on-success (DSRL's rule), a smaller "
        "--sac.init-temperature or a larger penalty"
    )


# ------------------------------------------------------------------------------------ setup
def load_base(cfg: TrainConfig, device: torch.device) -> tuple[MLPGenerator, Path]:
    gen, ck, _ = load_frozen_base(cfg.task, cfg.checkpoint, cfg.family, cfg.normalization, device)
    return gen, ck


def prepare_basis(cfg: TrainConfig, gen: MLPGenerator, out: Path) -> SteeringBasis | None:
    """The run's basis: reuse ``out/basis.npz`` (resume), load ``basis_file``, or probe."""
    if cfg.mode == "full":
        return None
    if cfg.k > gen.noise_dim:
        raise PSSError(f"field 'k' must be <= D={gen.noise_dim}, got {cfg.k}")
    h = gen.metadata.get("checkpoint_hash", "")
    path = out / "basis.npz"
    if path.exists():
        b = SteeringBasis.load(path, h, gen.noise_dim)
        if (b.k, b.kind) != (cfg.k, cfg.basis):
            raise PSSError(
                f"run folder basis has k={b.k}, kind={b.kind}; config asks k={cfg.k}, kind={cfg.basis}"
            )
        return b
    if cfg.basis_file is not None:
        src = SteeringBasis.load(cfg.basis_file, h, gen.noise_dim)
        if src.spectrum is None:
            raise PSSError(
                f"basis file '{cfg.basis_file}' carries no spectrum to rebuild k={cfg.k} from"
            )
        b = make_basis(src.spectrum, cfg.k, cfg.basis, cfg.basis_seed)
        b.save(path)
        plot_spectrum(src.spectrum.energy, out / "spectrum.png", cfg.k)
        return b
    run_probe(
        gen,
        cfg.task,
        out,
        cfg.probe_n,
        cfg.probe_delta,
        cfg.k,
        cfg.seed,
        min(cfg.n_envs, 4),
        cfg.basis,
        basis_seed=cfg.basis_seed,
    )
    return SteeringBasis.load(path, h, gen.noise_dim)


def _config_record(cfg: TrainConfig, ck: Path, gen: MLPGenerator) -> dict:
    d = dataclasses.asdict(cfg)
    d = {k: (str(v) if isinstance(v, Path) else v) for k, v in d.items()}
    return {
        "train": d,
        "checkpoint": str(ck),
        "checkpoint_hash": gen.metadata.get("checkpoint_hash"),
        "generator": gen.describe(),
        "pss_version": pss.__version__,
        "git_revision": git_revision(),
        "command": "pss train " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["train"] else None,
    }


# Fields that may change between a run and its resumption (they do not change what it computes).
_FREE_FIELDS = {
    "total_env_steps",
    "progress",
    "device",
    "run_dir",
    "log_every",
    "eval_n_envs",
    "threads",
    "estimate_only",
}


def _check_resume(saved: dict, now: dict) -> None:
    now = json.loads(dumps(now))  # compare in JSON form (tuples become lists)
    a, b = saved.get("train", {}), now["train"]
    if a:
        a = current_form(a)  # a field added since the run began takes its default
    diff = sorted(k for k in set(a) | set(b) if k not in _FREE_FIELDS and a.get(k) != b.get(k))
    if saved.get("checkpoint_hash") != now.get("checkpoint_hash"):
        diff.append("checkpoint contents")
    if diff:
        raise PSSError(
            f"run folder holds a run with different {diff}; use a new --run-dir (or delete it)"
        )


def _append_eval(path: Path, res: EvalResult, env_steps: int, wall: float) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(EVAL_FIELDS)
        w.writerow(
            [
                env_steps,
                f"{res.success_rate:.6f}",
                res.episodes,
                f"{res.ci_low:.6f}",
                f"{res.ci_high:.6f}",
                f"{wall:.1f}",
                f"{res.mean_length:.2f}",
            ]
        )


def _truncate_evals(path: Path, env_steps: int) -> None:
    if not path.exists():
        return
    with open(path) as f:
        rows = list(csv.reader(f))
    keep = [rows[0]] + [r for r in rows[1:] if r and int(r[0]) <= env_steps]
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        csv.writer(f).writerows(keep)
    os.replace(tmp, path)


def make_learner(
    cfg: TrainConfig,
    gen: MLPGenerator,
    basis: SteeringBasis | None,
    out: Path,
    device: torch.device,
) -> Learner:
    """The run's :class:`Learner` from its config (shared with ``pss robot train``)."""
    return Learner(
        out,
        task_spec(cfg.task).obs_dim,
        gen,
        basis,
        cfg.bound,
        cfg.sac,
        updates_per_step=cfg.gradient_steps_per_vector_step,
        warmup_steps=cfg.warmup_steps,
        replay_capacity=cfg.replay_capacity,
        device=device,
        seed=cfg.seed,
    )


def _eval_seeds(cfg: TrainConfig, index: int) -> tuple[int, int]:
    """(episode seed, policy seed) of the ``index``-th evaluation: the same episodes for every
    condition run with the same seed, so PSS and full latent are scored on identical starts."""
    return derive_seed(cfg.seed, "eval-episodes", index), derive_seed(
        cfg.seed, "eval-policy", index
    )


# ------------------------------------------------------------------------------------ train
def train(cfg: TrainConfig) -> Path:
    """Run or resume a training run; returns the run folder."""
    from pss.experiments.cost import estimate_cost, print_estimate

    cfg.validate()
    device = resolve_device(cfg.device)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    out = cfg.resolved_dir()
    gen, ck = load_base(cfg, device)
    if cfg.estimate_only:
        print_estimate(estimate_cost(cfg, gen, device), cfg, device)
        return out
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    record = _config_record(cfg, ck, gen)
    if (out / "checkpoints" / "latest.pt").exists() and (out / "config.json").exists():
        _check_resume(read_json(out / "config.json"), record)
    write_json(out / "config.json", record)
    basis = prepare_basis(cfg, gen, out)
    H = gen.horizon

    learner = make_learner(cfg, gen, basis, out, device)
    schedule = {
        "segment": 0,
        "next_eval": 0 if cfg.eval_at_start else cfg.eval_every,
        "best": -1.0,
        "wall": 0.0,
    }
    extra = learner.resume()
    c = learner.counters
    if extra is not None:
        schedule.update(extra["schedule"])
        learner.write("resume", {"time/resumed_at_env_steps": c.env_steps})
    _truncate_evals(out / "evals.csv", c.env_steps)

    venv = make_vector_env(
        cfg.task, cfg.n_envs, gen.normalization, chunk_horizon=H, end_on_success=cfg.end_on_success
    )
    lenv = LatentVectorEnv(venv, gen, basis, cfg.bound, latent=learner.latent)
    eval_envs: list = []

    def eval_venv():
        """The evaluation workers, started at the first evaluation (or estimate) that needs
        them. Evaluation always ends an episode at its first success (the success-rate
        metric); the training rule is cfg.end_on_success."""
        if not eval_envs:
            eval_envs.append(
                make_vector_env(
                    cfg.task,
                    min(cfg.eval_n_envs, cfg.eval_episodes),
                    gen.normalization,
                    chunk_horizon=H,
                    end_on_success=True,
                )
            )
        return eval_envs[0]

    bar = None
    try:
        if c.env_steps < cfg.total_env_steps and cfg.progress:
            print_estimate(
                estimate_cost(cfg, gen, device, eval_venv(), c.env_steps, schedule["next_eval"]),
                cfg,
                device,
            )
        bar = progress_bar(
            total=cfg.total_env_steps,
            initial=min(c.env_steps, cfg.total_env_steps),
            unit="step",
            desc=cfg.name,
            disable=not cfg.progress,
        )

        def eval_progress(done: int, total: int, successes: int) -> None:
            bar.set_postfix_str(
                f"eval {done}/{total} episodes, success {successes / max(done, 1):.2f}"
            )
            bar.update(0)  # a redraw, rate-limited by the bar's mininterval

        def run_eval(policy, index: int) -> EvalResult:
            ep_seed, _ = _eval_seeds(cfg, index)
            return evaluate(
                cfg.task,
                policy,
                H,
                gen.normalization,
                cfg.eval_episodes,
                seed=ep_seed,
                progress=False,
                venv=eval_venv(),
                on_episode=eval_progress if cfg.progress else None,
            )

        if cfg.eval_base and c.steps == 0 and not (out / "base_eval.json").exists():
            base = run_eval(generator_policy(gen, _eval_seeds(cfg, 0)[1]), 0)
            write_json(out / "base_eval.json", base.to_dict())

        t_start = time.time() - schedule["wall"]
        last_eval = float("nan")
        ep_success: list[float] = []
        next_log = c.env_steps + cfg.log_every
        obs, _ = lenv.reset(seed=derive_seed(cfg.seed, "train-env", schedule["segment"]))
        if c.steps == 0:
            if (out / "base_eval.json").exists():
                learner.write(
                    "base",
                    {"eval/base_success_rate": read_json(out / "base_eval.json")["success_rate"]},
                )
            ent = learner.sac.entropy_estimate(
                torch.as_tensor(obs, dtype=torch.float32, device=device)
            )
            learner.write(
                "init",
                {
                    "train/initial_entropy": ent,
                    "train/survival_margin": survival_margin(cfg, H, learner.sac.alpha, ent),
                },
            )
            warning = survival_warning(cfg, H, learner.sac.alpha, ent)
            if warning:
                learner.write("warning", {"message": warning})
                print(f"pss: warning: {warning}", file=sys.stderr)
        while True:
            if c.env_steps >= schedule["next_eval"]:
                index = schedule["segment"]
                policy = ActorPolicy(
                    learner.sac.actor, gen, basis, cfg.bound, _eval_seeds(cfg, index)[1]
                )
                res = run_eval(policy, index)
                wall = time.time() - t_start
                _append_eval(out / "evals.csv", res, c.env_steps, wall)
                learner.write(
                    "eval",
                    {
                        "eval/success_rate": res.success_rate,
                        "eval/ci_low": res.ci_low,
                        "eval/ci_high": res.ci_high,
                        "eval/mean_length": res.mean_length,
                    },
                )
                last_eval = res.success_rate
                if res.success_rate > schedule["best"]:
                    schedule["best"] = res.success_rate
                    atomic_torch_save(
                        {
                            "actor": learner.sac.actor.state_dict(),
                            "env_steps": c.env_steps,
                            "success_rate": res.success_rate,
                        },
                        out / "checkpoints" / "best_actor.pt",
                    )
                schedule["next_eval"] += cfg.eval_every
                schedule["segment"] += 1
                schedule["wall"] = wall
                learner.checkpoint({"schedule": schedule})
                # cut the episodes in flight: the resumed run restarts from exactly here
                obs, _ = lenv.reset(seed=derive_seed(cfg.seed, "train-env", schedule["segment"]))
                bar.set_postfix_str(f"success {last_eval:.2f}")
            if c.env_steps >= cfg.total_env_steps:
                break
            # act, step, final observation, store, update, log
            act = learner.act(obs)
            nxt, r_sum, term, trunc, info = lenv.step(act)
            ended = episode_ends(term, trunc)
            steps = info["steps"]
            reward = cfg.reward_scale * (r_sum + cfg.reward_offset * steps)
            learner.observe(
                obs,
                act,
                reward,
                final_observations(nxt, info, ended),
                term,
                env_steps=int(steps.sum()),
                episodes_ended=int(ended.sum()),
            )
            ep_success.extend(float(info["is_success"][i]) for i in np.flatnonzero(ended))
            obs = nxt
            bar.update(int(steps.sum()))
            learner.update()
            if c.env_steps >= next_log:
                next_log += cfg.log_every
                wall = time.time() - t_start
                vals = learner.train_metrics()
                if ep_success:
                    vals["train/episode_success"] = float(np.mean(ep_success))
                vals["time/env_steps_per_s"] = c.env_steps / max(wall, 1e-9)
                vals["time/update_s_share"] = c.update_seconds / max(wall, 1e-9)
                if "train/alpha" in vals:
                    vals["train/survival_margin"] = survival_margin(
                        cfg, H, vals["train/alpha"], vals["train/entropy"]
                    )
                learner.write("train", vals)
                ep_success = []
                bar.set_postfix_str(
                    f"success {last_eval:.2f}, {vals['time/env_steps_per_s']:.0f} steps/s"
                )
    finally:
        if bar is not None:
            bar.close()
        learner.close()
        lenv.close()
        for v in eval_envs:
            v.close()
    if (out / "evals.csv").exists():
        plot_curves(
            {f"{cfg.mode} ({cfg.family})": out / "evals.csv"}, out / "curve.png", title=cfg.name
        )
    return out


# ------------------------------------------------------------------------------------ eval
def config_from_record(rec: dict[str, Any], run_dir: Path | None = None) -> TrainConfig:
    """A :class:`TrainConfig` from its JSON form (``config.json``'s ``train``, a sweep entry)."""
    rec = dict(rec)
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(rec) - known)
    if unknown:
        raise PSSError(f"a run configuration has fields this PSS does not know: {unknown}")
    sac_cfg = SACConfig(**{**rec["sac"], "hidden": tuple(rec["sac"]["hidden"])})
    paths = {k: rec.get(k) and Path(rec[k]) for k in ("checkpoint", "normalization", "basis_file")}
    where = run_dir if run_dir is not None else rec.get("run_dir")
    return TrainConfig(**{**rec, **paths, "sac": sac_cfg, "run_dir": where and Path(where)})


def current_form(rec: dict[str, Any]) -> dict[str, Any]:
    """A recorded ``train`` configuration in the JSON form this PSS writes.

    Fields added to :class:`TrainConfig` or :class:`SACConfig` after the record was written take
    their defaults, so a run or sweep started by an older PSS still resumes; fields this PSS does
    not know are refused (:func:`config_from_record`).
    """
    d = json.loads(dumps(dataclasses.asdict(config_from_record(rec))))  # dumps writes Paths as str
    return {k: v for k, v in d.items() if k in rec or k not in ("run_dir", "progress")}


def load_run_config(run_dir: Path) -> TrainConfig:
    """The :class:`TrainConfig` recorded in a run folder's ``config.json``."""
    run_dir = Path(run_dir)
    if not (run_dir / "config.json").exists():
        raise PSSError(f"'{run_dir}' is not a training run folder (no config.json)")
    cfg = config_from_record(read_json(run_dir / "config.json")["train"], run_dir)
    return dataclasses.replace(cfg, basis_file=None)


def evaluate_run(
    run_dir: Path,
    episodes: int = 200,
    n_envs: int = 4,
    seed: int = 0,
    best: bool = False,
    device: str = "cpu",
    progress: bool = True,
) -> dict[str, Any]:
    """Evaluate a run's latest (or best) actor with the stochastic policy."""
    run_dir = Path(run_dir)
    cfg = load_run_config(run_dir)
    dev = resolve_device(device)
    gen, _ = load_base(cfg, dev)
    basis = (
        SteeringBasis.load(
            run_dir / "basis.npz", gen.metadata.get("checkpoint_hash"), gen.noise_dim
        )
        if cfg.mode == "pss"
        else None
    )
    sac = SAC(gen.obs_dim, basis.k if basis else gen.noise_dim, cfg.bound, cfg.sac, dev, cfg.seed)
    path = run_dir / "checkpoints" / ("best_actor.pt" if best else "latest.pt")
    if not path.exists():
        raise PSSError(
            f"'{path}' does not exist yet (the run has not reached its first evaluation)"
        )
    if best:
        st = safe_torch_load(path, "actor checkpoint", dev)
        actor_sd, steps = st["actor"], st["env_steps"]
    else:
        st = load_run_checkpoint(path, dev)
        actor_sd, steps = st["sac"]["actor"], st["counters"]["env_steps"]
    sac.actor.load_state_dict(actor_sd)
    res = evaluate(
        cfg.task,
        ActorPolicy(sac.actor, gen, basis, cfg.bound, derive_seed(seed, "eval-run-policy")),
        gen.horizon,
        gen.normalization,
        episodes,
        n_envs,
        seed,
        True,
        progress,
    ).to_dict()
    res.update(
        run=str(run_dir),
        actor=str(path),
        actor_env_steps=int(steps),
        mode=cfg.mode,
        family=gen.family,
    )
    return res
