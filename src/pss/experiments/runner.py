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
vector steps act with prior noise clipped to the bound; then ``utd`` updates per transition.

Resumption: a checkpoint is written right after every evaluation. At that point the training
episodes in flight are cut (stored as time-limit truncations, never terminals) and the workers
are reseeded from the checkpoint index, so a run killed at any moment and started again with the
same command continues exactly as if it had not been stopped (on the CPU).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

import pss
from pss.tasks import task_spec
from pss.envs.vector import episode_ends, final_observations, make_vector_env
from pss.errors import PSSError
from pss.experiments.bases import load_frozen_base
from pss.experiments.evaluate import EvalResult, evaluate
from pss.experiments.plots import plot_curves, plot_spectrum
from pss.experiments.probe import run_probe
from pss.generators.checkpoint import atomic_torch_save
from pss.generators.policy import MLPGenerator
from pss.rl.replay import ReplayBuffer
from pss.rl.sac import SAC, SACConfig
from pss.steering.basis import BasisKind, SteeringBasis
from pss.steering.latent_env import LatentMap, LatentVectorEnv
from pss.utils.common import (
    JsonlLog,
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
    """Online SAC on the noise of a frozen generator. Defaults are the paper's Diffusion-Lift PSS."""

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
    total_env_steps: int = 1_000_000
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
    utd: float = 30.0
    """SAC updates per transition (30 Lift, 20 otherwise)."""
    reward_offset: float = -1.0
    """Added to the reward of every executed low-level step (DSRL's success - 1)."""
    reward_scale: float = 1.0
    end_on_success: bool = True
    """End a training episode at its first success (False: DPPO/DSRL's never-ending episodes, the
    reward then stays at 1 + reward_offset while success holds). Evaluation always ends at success."""
    sac: SACConfig = field(default_factory=SACConfig)
    replay_capacity: int = 1_000_000
    seed: int = 0
    device: str = "auto"
    threads: int = 1
    """torch CPU threads of the learner (1 is fastest on 2 cores next to the env workers)."""
    run_dir: Path | None = None
    """Run folder (default runs/<name>-s<seed>)."""
    name: str = "run"
    log_every: int = 2000
    """Env steps between train/* log lines."""
    progress: bool = True

    def validate(self) -> None:
        checks = [
            ("k", self.k >= 1, "an integer >= 1"),
            ("bound", self.bound > 0, "a positive number"),
            ("n_envs", self.n_envs >= 1, "an integer >= 1"),
            ("total_env_steps", self.total_env_steps >= 1, "an integer >= 1"),
            ("eval_every", self.eval_every >= 1, "an integer >= 1"),
            ("eval_episodes", self.eval_episodes >= 1, "an integer >= 1"),
            ("utd", self.utd >= 0, "a number >= 0"),
            ("warmup_steps", self.warmup_steps >= 0, "an integer >= 0"),
            ("probe_n", self.probe_n >= 1, "an integer >= 1"),
        ]
        for name, ok, expected in checks:
            if not ok:
                raise PSSError(f"field '{name}' must be {expected}, got {getattr(self, name)!r}")
        task_spec(self.task)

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
    learns to avoid success. A positive margin means no such "survival bonus".
    """
    penalty = -cfg.reward_scale * cfg.reward_offset * horizon
    return penalty - alpha * entropy * int(cfg.sac.backup_entropy)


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
        from pss.steering.basis import make_basis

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
    }


_FREE_FIELDS = {
    "total_env_steps",
    "progress",
    "device",
    "run_dir",
    "log_every",
    "eval_n_envs",
    "threads",
}


def _check_resume(saved: dict, now: dict) -> None:
    import json

    from pss.utils.common import dumps

    now = json.loads(dumps(now))  # compare in JSON form (tuples become lists)
    a, b = saved.get("train", {}), now["train"]
    diff = sorted(k for k in set(a) | set(b) if k not in _FREE_FIELDS and a.get(k) != b.get(k))
    if saved.get("checkpoint_hash") != now.get("checkpoint_hash"):
        diff.append("checkpoint contents")
    if diff:
        raise PSSError(
            f"run folder holds a run with different {diff}; use a new --run-dir (or delete it)"
        )


class ActorPolicy:
    """The SAC actor composed with the latent map and the generator: a chunk policy for evaluation."""

    def __init__(
        self,
        sac: SAC,
        gen: MLPGenerator,
        basis: SteeringBasis | None,
        bound: float,
        seed: int,
        deterministic: bool = False,
    ) -> None:
        self.sac, self.gen, self.bound, self.deterministic = sac, gen, bound, deterministic
        self.latent = LatentMap(gen, basis, seed)
        self.g = torch.Generator(device=sac.device).manual_seed(seed + 1)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        a = self.sac.act(obs, self.deterministic, self.g)
        w = self.latent(torch.as_tensor(a, device=self.gen.device))
        return (
            self.gen.decode(torch.as_tensor(obs, dtype=torch.float32, device=self.gen.device), w)
            .cpu()
            .numpy()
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


# ------------------------------------------------------------------------------------ train
def train(cfg: TrainConfig) -> Path:
    """Run or resume a training run; returns the run folder."""
    cfg.validate()
    device = resolve_device(cfg.device)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    out = cfg.resolved_dir()
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    gen, ck = load_base(cfg, device)
    record = _config_record(cfg, ck, gen)
    latest = out / "checkpoints" / "latest.pt"
    if latest.exists() and (out / "config.json").exists():
        _check_resume(read_json(out / "config.json"), record)
    write_json(out / "config.json", record)
    basis = prepare_basis(cfg, gen, out)
    spec = task_spec(cfg.task)
    H = gen.horizon

    sac = SAC(
        spec.obs_dim,
        basis.k if basis is not None else gen.noise_dim,
        cfg.bound,
        cfg.sac,
        device,
        cfg.seed,
    )
    replay = ReplayBuffer(cfg.replay_capacity, spec.obs_dim, sac.act_dim, device)
    state = {
        "env_steps": 0,
        "vector_steps": 0,
        "segment": 0,
        "next_eval": 0 if cfg.eval_at_start else cfg.eval_every,
        "update_debt": 0.0,
        "episodes": 0,
        "best": -1.0,
        "wall": 0.0,
    }
    warm_rng = np.random.default_rng(cfg.seed + 5)
    venv = make_vector_env(
        cfg.task, cfg.n_envs, gen.normalization, chunk_horizon=H, end_on_success=cfg.end_on_success
    )
    lenv = LatentVectorEnv(venv, gen, basis, cfg.bound, cfg.seed + 3)
    # Evaluation always ends an episode at its first success (the success-rate metric); the
    # training rule is cfg.end_on_success.
    eval_venv = make_vector_env(
        cfg.task,
        min(cfg.eval_n_envs, cfg.eval_episodes),
        gen.normalization,
        chunk_horizon=H,
        end_on_success=True,
    )
    if latest.exists():
        st = torch.load(latest, map_location=device, weights_only=False)
        sac.load_state_dict(st["sac"])
        state.update(st["state"])
        warm_rng.bit_generator.state = st["warm_rng"]
        lenv.latent.rng.set_state(st["latent_rng"])
        replay.load(out / "checkpoints" / "replay.npz")
    _truncate_evals(out / "evals.csv", state["env_steps"])
    log = JsonlLog(out / "metrics.jsonl")
    log.truncate("env_steps", state["env_steps"])
    from torch.utils.tensorboard import SummaryWriter

    tb = SummaryWriter(str(out / "tb"), purge_step=state["env_steps"] or None)

    def emit(kind: str, values: dict[str, float]) -> None:
        log.write(event=kind, env_steps=state["env_steps"], **values)
        for k, v in values.items():
            if isinstance(v, (int, float)) and math.isfinite(v):
                tb.add_scalar(k, v, state["env_steps"])

    def checkpoint() -> None:
        replay.save(out / "checkpoints" / "replay.npz")
        atomic_torch_save(
            {
                "sac": sac.state_dict(),
                "state": dict(state),
                "warm_rng": warm_rng.bit_generator.state,
                "latent_rng": lenv.latent.rng.get_state(),
            },
            latest,
        )

    def run_eval() -> EvalResult:
        n_eval = state["segment"]
        policy = ActorPolicy(sac, gen, basis, cfg.bound, cfg.seed * 7919 + 1000 + n_eval)
        return evaluate(
            cfg.task,
            policy,
            H,
            gen.normalization,
            cfg.eval_episodes,
            seed=cfg.seed * 7919 + 100 * n_eval,
            progress=False,
            venv=eval_venv,
        )

    if cfg.eval_base and state["vector_steps"] == 0 and not (out / "base_eval.json").exists():
        from pss.experiments.evaluate import generator_policy

        base = evaluate(
            cfg.task,
            generator_policy(gen, cfg.seed * 7919 + 1000),
            H,
            gen.normalization,
            cfg.eval_episodes,
            seed=cfg.seed * 7919,
            progress=False,
            venv=eval_venv,
        )
        write_json(out / "base_eval.json", base.to_dict())

    bar = progress_bar(
        total=cfg.total_env_steps,
        initial=min(state["env_steps"], cfg.total_env_steps),
        unit="step",
        desc=cfg.name,
        disable=not cfg.progress,
    )
    t_start = time.time() - state["wall"]
    last_eval = float("nan")
    ep_success: list[float] = []
    metrics_acc: dict[str, float] = {}
    n_metric = 0
    next_log = state["env_steps"] + cfg.log_every
    try:
        obs, _ = lenv.reset(seed=cfg.seed * 7919 + 13 * state["segment"] + 1)
        if state["vector_steps"] == 0:
            if (out / "base_eval.json").exists():
                emit(
                    "base",
                    {"eval/base_success_rate": read_json(out / "base_eval.json")["success_rate"]},
                )
            ent = sac.entropy_estimate(torch.as_tensor(obs, dtype=torch.float32, device=device))
            emit(
                "init",
                {
                    "train/initial_entropy": ent,
                    "train/survival_margin": survival_margin(cfg, H, sac.alpha, ent),
                },
            )
        while True:
            if state["env_steps"] >= state["next_eval"]:
                res = run_eval()
                wall = time.time() - t_start
                _append_eval(out / "evals.csv", res, state["env_steps"], wall)
                emit(
                    "eval",
                    {
                        "eval/success_rate": res.success_rate,
                        "eval/ci_low": res.ci_low,
                        "eval/ci_high": res.ci_high,
                        "eval/mean_length": res.mean_length,
                    },
                )
                last_eval = res.success_rate
                if res.success_rate > state["best"]:
                    state["best"] = res.success_rate
                    atomic_torch_save(
                        {
                            "actor": sac.actor.state_dict(),
                            "env_steps": state["env_steps"],
                            "success_rate": res.success_rate,
                        },
                        out / "checkpoints" / "best_actor.pt",
                    )
                state["next_eval"] += cfg.eval_every
                state["segment"] += 1
                state["wall"] = wall
                checkpoint()
                obs, _ = lenv.reset(
                    seed=cfg.seed * 7919 + 13 * state["segment"] + 1
                )  # cut episodes in flight
                bar.set_postfix(success=f"{last_eval:.2f}")
            if state["env_steps"] >= cfg.total_env_steps:
                break
            if state["vector_steps"] < cfg.warmup_steps:
                act = np.clip(
                    warm_rng.standard_normal((cfg.n_envs, sac.act_dim)), -cfg.bound, cfg.bound
                ).astype(np.float32)
            else:
                act = sac.act(obs)
            nxt, r_sum, term, trunc, info = lenv.step(act)
            ended = episode_ends(term, trunc)
            steps = info["steps"]
            reward = cfg.reward_scale * (r_sum + cfg.reward_offset * steps)
            replay.add(
                obs, act, reward, final_observations(nxt, info, ended), term.astype(np.float32)
            )
            for i in np.flatnonzero(ended):
                ep_success.append(float(info["is_success"][i]))
            state["episodes"] += int(ended.sum())
            obs = nxt
            state["env_steps"] += int(steps.sum())
            state["vector_steps"] += 1
            bar.update(int(steps.sum()))
            if state["vector_steps"] > cfg.warmup_steps or (cfg.warmup_steps == 0):
                state["update_debt"] += cfg.utd * cfg.n_envs
                n_up = int(state["update_debt"])
                if n_up > 0 and len(replay) >= 1:
                    state["update_debt"] -= n_up
                    m = sac.update(replay.sample(n_up, cfg.sac.batch_size, sac.rng))
                    for k, v in m.items():
                        metrics_acc[k] = metrics_acc.get(k, 0.0) + v
                    n_metric += 1
            if state["env_steps"] >= next_log:
                next_log += cfg.log_every
                wall = time.time() - t_start
                vals = (
                    {f"train/{k}": v / n_metric for k, v in metrics_acc.items()} if n_metric else {}
                )
                if ep_success:
                    vals["train/episode_success"] = float(np.mean(ep_success))
                vals["time/env_steps_per_s"] = state["env_steps"] / max(wall, 1e-9)
                vals["train/updates"] = float(sac.updates)
                if n_metric:
                    vals["train/survival_margin"] = survival_margin(
                        cfg, H, vals["train/alpha"], vals["train/entropy"]
                    )
                emit("train", vals)
                metrics_acc, n_metric, ep_success = {}, 0, []
                bar.set_postfix(
                    success=f"{last_eval:.2f}", sps=f"{vals['time/env_steps_per_s']:.0f}"
                )
    finally:
        bar.close()
        tb.close()
        lenv.close()
        eval_venv.close()
    if (out / "evals.csv").exists():
        plot_curves(
            {f"{cfg.mode} ({cfg.family})": out / "evals.csv"}, out / "curve.png", title=cfg.name
        )
    return out


# ------------------------------------------------------------------------------------ eval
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
    if not (run_dir / "config.json").exists():
        raise PSSError(f"'{run_dir}' is not a training run folder (no config.json)")
    rec = read_json(run_dir / "config.json")["train"]
    sac_cfg = SACConfig(**{**rec["sac"], "hidden": tuple(rec["sac"]["hidden"])})
    cfg = TrainConfig(
        **{
            **rec,
            "sac": sac_cfg,
            "checkpoint": rec["checkpoint"] and Path(rec["checkpoint"]),
            "normalization": rec["normalization"] and Path(rec["normalization"]),
            "basis_file": None,
            "run_dir": run_dir,
        }
    )
    dev = resolve_device(device)
    gen, _ = load_base(cfg, dev)
    basis = (
        SteeringBasis.load(
            run_dir / "basis.npz", gen.metadata.get("checkpoint_hash"), gen.noise_dim
        )
        if cfg.mode == "pss"
        else None
    )
    sac = SAC(gen.obs_dim, basis.k if basis else gen.noise_dim, cfg.bound, sac_cfg, dev, cfg.seed)
    path = run_dir / "checkpoints" / ("best_actor.pt" if best else "latest.pt")
    if not path.exists():
        raise PSSError(
            f"'{path}' does not exist yet (the run has not reached its first evaluation)"
        )
    st = torch.load(path, map_location=dev, weights_only=False)
    sac.actor.load_state_dict(st["actor"] if best else st["sac"]["actor"])
    steps = st["env_steps"] if best else st["state"]["env_steps"]
    res = evaluate(
        cfg.task,
        ActorPolicy(sac, gen, basis, cfg.bound, seed + 12345),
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
