"""What a training run will cost, printed before it starts (``pss train``, ``--estimate-only``).

Counts come from the config (env steps, vector steps, gradient steps, evaluations); times come
from a short measurement on this machine: a few SAC updates of the run's network size on random
data (a scratch agent: the run's own agent and streams are untouched) and a few vector steps of
the evaluation workers with the frozen base (they are reseeded before every evaluation).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

import torch

from pss.experiments.evaluate import generator_policy
from pss.generators.base import Generator, camera_options
from pss.learning.build import sac_observation_spec
from pss.observation import ObservationSpec
from pss.rl.replay import Batch
from pss.rl.sac import SAC
from pss.tasks import task_spec
from pss.utils.common import derive_seed


@dataclass(frozen=True)
class CostEstimate:
    env_steps: int
    """Env steps still to run."""
    vector_steps: int
    gradient_steps: int
    evaluations: int
    eval_episodes: int
    update_s: float
    """Measured seconds per gradient step."""
    vector_step_s: float
    """Measured seconds per vector step (decode + env workers); nan if not measured."""
    eval_episode_s: float
    """Upper bound of seconds per evaluation episode (the task's time limit)."""
    base_evaluations: int = 0
    """1 when the frozen base is still to be evaluated (``eval_base``, a run not yet begun)."""

    @property
    def learn_s(self) -> float:
        return self.gradient_steps * self.update_s

    @property
    def env_s(self) -> float:
        return self.vector_steps * self.vector_step_s if math.isfinite(self.vector_step_s) else 0.0

    @property
    def eval_s(self) -> float:
        return (self.evaluations + self.base_evaluations) * self.eval_episodes * self.eval_episode_s

    @property
    def total_s(self) -> float:
        return self.learn_s + self.env_s + self.eval_s


def scheduled_evaluations(total: int, every: int, first: int) -> int:
    """Evaluations of a run at ``first, first + every, ...`` that are at or below ``total``."""
    return (total - first) // every + 1 if first <= total else 0


def _time_updates(
    cfg, act_dim: int, obs_spec: ObservationSpec, device: torch.device, n: int = 3
) -> float:
    sac = SAC(obs_spec, act_dim, cfg.bound, cfg.sac, device, seed=derive_seed(0, "cost-sac"))
    g = torch.Generator(device="cpu").manual_seed(derive_seed(0, "cost-batches"))
    B = cfg.sac.batch_size

    def obs() -> dict[str, torch.Tensor]:
        return {
            n: (
                torch.randint(0, 256, (1, B, *f.shape), generator=g, dtype=torch.uint8)
                if f.dtype == "uint8"
                else torch.randn(1, B, *f.shape, generator=g)
            ).to(device)
            for n, f in obs_spec.items()
        }

    def batch() -> Batch:
        return Batch(
            obs(),
            (torch.rand(1, B, act_dim, generator=g) * 2 - 1).to(device) * cfg.bound,
            torch.randn(1, B, generator=g).to(device),
            obs(),
            torch.zeros(1, B, device=device),
        )

    sac.update(batch())  # first call: allocation, kernel choice
    if device.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(n):
        sac.update(batch())
    if device.type == "cuda":
        torch.cuda.synchronize()
    return (time.perf_counter() - t0) / n


def _time_vector_steps(gen: Generator, venv, n: int = 5) -> float:
    policy = generator_policy(gen, 0)
    obs, _ = venv.reset(seed=0)
    obs, *_ = venv.step(policy(obs))  # the first step includes worker start-up
    t0 = time.perf_counter()
    for _ in range(n):
        obs, *_ = venv.step(policy(obs))
    return (time.perf_counter() - t0) / n


def estimate_cost(
    cfg,
    gen: Generator,
    device: torch.device,
    venv=None,
    done_env_steps: int = 0,
    next_eval: int | None = None,
    base_pending: bool | None = None,
) -> CostEstimate:
    """Counts from ``cfg`` (a :class:`~pss.learning.config.TrainConfig`) and times measured
    here, for the part of the run after ``done_env_steps`` whose next evaluation is due at
    ``next_eval`` env steps. ``venv`` (evaluation workers, ``ChunkEnv``) is used for the env
    timing when given. ``base_pending``: whether the frozen base is still to be evaluated (the
    runner knows; default: ``eval_base`` on a run not yet begun)."""
    from pss.envs.vector import make_vector_env

    spec = task_spec(cfg.task)
    H = gen.horizon
    remaining = max(0, cfg.total_env_steps - done_env_steps)
    per_vector = cfg.n_envs * H  # full chunks; episodes ending inside a chunk add a few
    vector_steps = math.ceil(remaining / per_vector)
    done_vector = done_env_steps // per_vector
    warm_left = max(0, cfg.warmup_steps - done_vector)
    gradient_steps = int(max(0, vector_steps - warm_left) * cfg.gradient_steps_per_vector_step)
    # evaluations fall due at next_eval, next_eval + eval_every, ... up to the budget (the run
    # evaluates once more when its last vector step reaches a due point)
    if next_eval is None:
        next_eval = 0 if cfg.eval_at_start else cfg.eval_every
    evaluations = scheduled_evaluations(cfg.total_env_steps, cfg.eval_every, next_eval)
    # the frozen base's evaluation runs once, before the first vector step (runner)
    if base_pending is None:
        base_pending = cfg.eval_base and done_env_steps == 0
    base_evaluations = int(base_pending)
    act_dim = cfg.k if cfg.mode == "pss" else gen.noise_dim
    obs_spec = sac_observation_spec(cfg, gen)  # what the run's SAC observes, a camera included
    update_s = _time_updates(cfg, act_dim, obs_spec, device) if gradient_steps else 0.0
    own = venv is None
    try:
        if own:
            venv = make_vector_env(
                cfg.task,
                1,
                gen.normalization,
                chunk_horizon=H,
                asynchronous=False,
                **camera_options(gen, cfg.env_options()),
            )
        vs = _time_vector_steps(gen, venv)
        n_eval = venv.num_envs
    finally:
        if own and venv is not None:
            venv.close()
    # vector steps of n_eval workers in parallel; training runs n_envs of them
    vector_step_s = vs * max(1.0, cfg.n_envs / n_eval) if own else vs
    eval_episode_s = vs * math.ceil(spec.horizon / H) / n_eval
    return CostEstimate(
        remaining,
        vector_steps,
        gradient_steps,
        evaluations,
        cfg.eval_episodes,
        update_s,
        vector_step_s,
        eval_episode_s,
        base_evaluations,
    )


def human(seconds: float) -> str:
    """``93 s``, ``12 min``, ``3.4 h``, ``14.7 days``."""
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 2 * 3600:
        return f"{seconds / 60:.0f} min"
    if seconds < 2 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def describe(est: CostEstimate, cfg, device: torch.device) -> list[str]:
    """The lines ``pss train`` prints before it starts."""
    from pss.learning.presets import PRESETS

    rate = cfg.gradient_steps_per_vector_step
    unit = (
        f"{cfg.updates_per_transition:g} per transition x {cfg.n_envs} envs"
        if cfg.updates_per_transition is not None
        else f"{rate:g} per vector step"
    )
    lines = [
        f"{cfg.name}: {est.env_steps:,} env steps to go (~{est.vector_steps:,} vector steps of "
        f"{cfg.n_envs} envs), ~{est.gradient_steps:,} gradient steps ({unit}, after "
        f"{cfg.warmup_steps:,} warm-up vector steps), {est.evaluations} evaluations x "
        f"{est.eval_episodes} episodes"
        + (" (plus one of the frozen base)" if est.base_evaluations else ""),
        f"  measured here: {est.update_s * 1e3:.1f} ms per gradient step "
        f"({'x'.join(str(h) for h in cfg.sac.hidden)} networks, batch {cfg.sac.batch_size}), "
        f"{est.vector_step_s * 1e3:.0f} ms per vector step -> about {human(est.total_s)} "
        f"(learning {human(est.learn_s)}, env {human(est.env_s)}, evaluations up to "
        f"{human(est.eval_s)})",
    ]
    cpu_name = cfg.name + "-cpu"
    if est.total_s > 86400 and cpu_name in PRESETS and device.type == "cpu":
        lines.append(
            f"  on a CPU this takes days; the CPU-scale variant is `pss train {cpu_name}` "
            "(README, presets)"
        )
    return lines


def print_estimate(est: CostEstimate, cfg, device: torch.device) -> None:
    print("\n".join(describe(est, cfg, device)), file=sys.stderr, flush=True)
