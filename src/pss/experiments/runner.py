"""``pss train``: the simulated loop around the learner (PSS or full latent on a frozen base).

Protocol (paper Sec. III-A; docs/learning.md): one learner step = one generator query for every
worker; up to H low-level actions execute, their rewards are summed and shifted
(:func:`~pss.learning.rewards.shaped_reward`), gamma is applied once per query, and ``d`` is
true only for real termination (or, with ``time_limit_terminal``, DSRL's rule, for the time limit
too). Env steps count executed low-level actions over all training workers. Warm-up vector steps
act with prior noise clipped to the bound; then ``updates_per_vector_step`` gradient steps follow
every vector step (DSRL's ``utd``). The loop reads in CleanRL's order: act, step, final
observation, store, update, log; evaluations and checkpoints on a schedule.

Run folder: docs/run-folder.md. A checkpoint is published right after every evaluation and once
more when the budget is spent. At an evaluation the training episodes in flight are cut (their
last transitions are stored without a terminal flag) and the workers are reseeded from the
number of cuts so far, so a run killed at any moment and started again with the same command
continues exactly as if it had not been stopped (on the CPU).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pss.envs.vector import episode_ends, final_observations, make_vector_env, workers_closed
from pss.errors import PSSError
from pss.experiments.base_eval import SharedBaseEval, base_eval_key
from pss.experiments.evaluate import EvalResult, evaluate, generator_policy
from pss.generators.base import camera_options
from pss.learning.build import load_base, make_learner, prepare_basis
from pss.learning.config import TrainConfig
from pss.learning.diagnostics import ValueCheck
from pss.learning.learner import WriteHook
from pss.learning.rewards import (
    reward_shaping,
    shaped_reward,
    survival_margin,
    survival_warning,
)
from pss.learning.run_folder import EvalLog, check_resume, config_record
from pss.rl.encoders import to_tensors
from pss.steering.latent_env import LatentVectorEnv
from pss.utils import stopping
from pss.utils.checkpoint import atomic_torch_save
from pss.utils.common import (
    derive_seed,
    progress_bar,
    read_json,
    resolve_device,
    write_json,
)
from pss.utils.figures import plot_curves
from pss.utils.folders import FolderChanges, RunLock
from pss.utils.paths import check_output_dir


def eval_seeds(cfg: TrainConfig, index: int) -> tuple[int, int]:
    """(episode seed, policy seed) of the ``index``-th evaluation: the same episodes for every
    condition run with the same seed, so PSS and full latent are scored on identical starts."""
    return derive_seed(cfg.seed, "eval-episodes", index), derive_seed(
        cfg.seed, "eval-policy", index
    )


def train(
    cfg: TrainConfig, on_write: WriteHook | None = None, base_eval_cache: Path | None = None
) -> Path:
    """Run or resume a training run; returns the run folder.

    ``base_eval_cache``: a folder shared by the runs of a sweep, where the frozen base's
    evaluation (``eval_base``) is published once per key and copied by every run that would
    repeat it (:mod:`pss.experiments.base_eval`); ``None`` evaluates in the run.

    ``on_write(name)`` is called after every write the run makes to its folder (``evals``,
    ``metrics``, ``best``, and the checkpoint's ``replay``, ``manifest``, ``cleanup``): the tests'
    fault injection.
    """

    cfg.validate()
    device = resolve_device(cfg.device)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    out = cfg.resolved_dir()
    if not cfg.estimate_only:
        check_output_dir(out, "run_dir")
    gen, ck = load_base(cfg, device)
    try:
        return _start(cfg, gen, ck, device, out, on_write, base_eval_cache)
    finally:
        gen.close()  # a served base's connection


def _start(cfg: TrainConfig, gen, ck, device, out: Path, on_write, base_eval_cache) -> Path:
    """``train`` once its base is loaded: the checks, the estimate or the folder, the run."""
    from pss.experiments.cost import estimate_cost, print_estimate

    # checked before --estimate-only returns: an estimate of an impossible run is refused too
    if cfg.mode == "pss" and cfg.k > gen.noise_dim:
        raise PSSError(
            f"field 'k' must be <= the base's noise dimension D={gen.noise_dim}, got {cfg.k}"
        )
    if cfg.estimate_only:
        print_estimate(estimate_cost(cfg, gen, device), cfg, device)
        return out
    hook = on_write or (lambda name: None)
    changes = FolderChanges(out)  # a refusal before the first step leaves the folder as it was
    out.mkdir(parents=True, exist_ok=True)
    try:
        lock = RunLock(out)  # a second writer (an orphan, a parallel rerun) is refused here
    except PSSError:
        if not changes.existed:  # we made the folder just now; the other writer did not
            changes.undo()
        raise
    with changes:
        try:
            record = config_record(cfg, ck, gen)
            if (out / "config.json").exists() and (out / "checkpoints" / "latest.pt").exists():
                check_resume(read_json(out / "config.json", "run configuration"), record)
            write_json(out / "config.json", record)
            basis = prepare_basis(cfg, gen, out)
            norm = gen.normalization.digest() if gen.normalization is not None else ""
            shared = SharedBaseEval(base_eval_cache, base_eval_key(cfg, record, norm, str(device)))
            return _train(cfg, gen, basis, out, device, hook, on_write, shared, changes.commit)
        finally:
            lock.release()


@dataclasses.dataclass
class Schedule:
    """When a run evaluates and checkpoints, and what a checkpoint restores to go on with the
    same run (docs/run-folder.md). Checkpoints keep it as a plain dict (:meth:`to_dict`)."""

    next_eval: int = 0
    """The env step count at which the next evaluation is due."""
    segment: int = 0
    """Evaluations done: the index of the next one's episode and policy seeds."""
    resets: int = 0
    """Reseeded resets of the training workers so far (one after every checkpoint)."""
    best: float = -1.0
    """The best evaluated success so far (``best_actor.pt``)."""
    wall: float = 0.0
    """Wall seconds the run had spent at its last checkpoint."""
    ep_success: list[float] = dataclasses.field(default_factory=list)
    """Training episodes ended since the last train/* line."""

    @classmethod
    def start(cls, cfg: TrainConfig) -> Schedule:
        return cls(next_eval=0 if cfg.eval_at_start else cfg.eval_every)

    @classmethod
    def restored(cls, cfg: TrainConfig, saved: dict[str, Any]) -> Schedule:
        """A checkpoint's schedule (one written before ``resets`` existed reset once per
        evaluation, so its ``segment`` is its count)."""
        known = {f.name for f in dataclasses.fields(cls)}
        vals = {"resets": int(saved.get("segment", 0))}
        vals.update({k: v for k, v in saved.items() if k in known})
        return dataclasses.replace(cls.start(cfg), **vals)

    def due(self, env_steps: int) -> bool:
        return env_steps >= self.next_eval

    def finished(self, env_steps: int, total_env_steps: int) -> bool:
        """A run whose budget is spent and whose last evaluation is done."""
        return total_env_steps <= env_steps < self.next_eval

    def evaluated(self, every: int, wall: float) -> None:
        """An evaluation is done: the next is due ``every`` env steps later, and the checkpoint
        that follows cuts the episodes in flight (the workers are reseeded)."""
        self.next_eval += every
        self.segment += 1
        self.checkpointed(wall)

    def checkpointed(self, wall: float) -> None:
        self.resets += 1
        self.wall = wall

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class _Evaluations:
    """The evaluation workers, started at the first evaluation (or estimate) that needs them,
    and one evaluation of a chunk policy on the ``index``-th evaluation's episodes. Evaluation
    always ends an episode at its first success (the success-rate metric); the training rule is
    ``cfg.end_on_success``."""

    def __init__(self, cfg: TrainConfig, gen) -> None:
        self.cfg, self.gen = cfg, gen
        self.envs: list = []
        self.bar = None
        """The run's progress bar, once there is one: evaluations report on it."""

    def venv(self):
        if not self.envs:
            self.envs.append(
                make_vector_env(
                    self.cfg.task,
                    min(self.cfg.eval_n_envs, self.cfg.eval_episodes),
                    self.gen.normalization,
                    chunk_horizon=self.gen.horizon,
                    end_on_success=True,
                    **camera_options(self.gen, self.cfg.env_options()),
                )
            )
        return self.envs[0]

    def _progress(self, done: int, total: int, successes: int) -> None:
        self.bar.set_postfix_str(
            f"eval {done}/{total} episodes, success {successes / max(done, 1):.2f}"
        )
        self.bar.update(0)  # a redraw, rate-limited by the bar's mininterval

    def __call__(self, policy, index: int, on_step=None) -> EvalResult:
        ep_seed, _ = eval_seeds(self.cfg, index)
        return evaluate(
            self.cfg.task,
            policy,
            self.gen.horizon,
            self.gen.normalization,
            self.cfg.eval_episodes,
            seed=ep_seed,
            progress=False,
            venv=self.venv(),
            on_episode=self._progress if self.cfg.progress and self.bar is not None else None,
            on_step=on_step,
        )


class _TrainLines:
    """The ``train/*`` lines, on a fixed grid of ``log_every`` env steps, with the success of
    the episodes ended since the previous line (kept in the checkpoint, like the learner's
    metric sums, so a resumed run logs the same lines)."""

    def __init__(self, cfg: TrainConfig, learner, horizon: int, ep_success: list[float]) -> None:
        self.cfg, self.learner, self.horizon = cfg, learner, horizon
        self.ep_success = list(ep_success)
        self.next_at = self._after(learner.counters.env_steps)

    def _after(self, steps: int) -> int:
        return (steps // self.cfg.log_every + 1) * self.cfg.log_every

    def ended(self, info: dict, ended: np.ndarray) -> None:
        self.ep_success.extend(float(info["is_success"][i]) for i in np.flatnonzero(ended))

    def maybe_write(self, wall: float) -> float | None:
        """Write a line when the grid is reached; returns its env steps/s (None: no line)."""
        c = self.learner.counters
        if c.env_steps < self.next_at:
            return None
        self.next_at = self._after(c.env_steps)
        vals = self.learner.train_metrics()
        if self.ep_success:
            vals["train/episode_success"] = float(np.mean(self.ep_success))
        vals["time/env_steps_per_s"] = c.env_steps / max(wall, 1e-9)
        vals["time/update_s_share"] = c.update_seconds / max(wall, 1e-9)
        if "train/alpha" in vals:
            vals["train/survival_margin"] = survival_margin(
                self.cfg, self.horizon, vals["train/alpha"], vals["train/entropy"]
            )
        self.learner.write("train", vals)
        self.ep_success = []
        return vals["time/env_steps_per_s"]


def _first_lines(cfg: TrainConfig, learner, out: Path, obs, horizon: int, device) -> None:
    """Once per run (a resume must not draw from the restored streams): the base's success, the
    untrained actor's entropy and survival margin, and the survival-bonus warning."""
    if (out / "base_eval.json").exists():
        rate = read_json(out / "base_eval.json")["success_rate"]
        learner.write("base", {"eval/base_success_rate": rate})
    ent = learner.sac.entropy_estimate(to_tensors(learner.obs_spec, learner.sac_view(obs), device))
    learner.write(
        "init",
        {
            "train/initial_entropy": ent,
            "train/survival_margin": survival_margin(cfg, horizon, learner.sac.alpha, ent),
        },
    )
    warning = survival_warning(cfg, horizon, learner.sac.alpha, ent)
    if warning:
        learner.write("warning", {"message": warning})
        print(f"pss: warning: {warning}", file=sys.stderr)


def _evaluation(
    cfg: TrainConfig,
    learner,
    schedule: Schedule,
    evals: EvalLog,
    run_eval: _Evaluations,
    hook,
    out: Path,
    wall: float,
    ep_success: list[float],
) -> float:
    """The scheduled evaluation: evals.csv, its metrics line, the best actor, the checkpoint
    (the schedule advanced first, so a resume starts after it); returns the success rate."""
    c = learner.counters
    res, diagnostics = _evaluate_actor(cfg, learner, schedule.segment, run_eval)
    evals.append(res, c.env_steps, wall)
    hook("evals")
    learner.write(
        "eval",
        {
            "eval/success_rate": res.success_rate,
            "eval/ci_low": res.ci_low,
            "eval/ci_high": res.ci_high,
            "eval/mean_length": res.mean_length,
            **diagnostics,
        },
    )
    hook("metrics")
    if res.success_rate > schedule.best:
        schedule.best = res.success_rate
        atomic_torch_save(
            {
                "actor": learner.sac.actor.state_dict(),
                "env_steps": c.env_steps,
                "success_rate": res.success_rate,
                "adapt": learner.adapt_state(),  # the basis this actor steered along
            },
            out / "checkpoints" / "best_actor.pt",
        )
        hook("best")
    schedule.evaluated(cfg.eval_every, wall)
    schedule.ep_success = ep_success
    learner.checkpoint({"schedule": schedule.to_dict()})
    return res.success_rate


def _train(
    cfg, gen, basis, out: Path, device, hook, on_write, shared: SharedBaseEval, started=None
) -> Path:
    H = gen.horizon
    evals = EvalLog(out / "evals.csv")
    learner = make_learner(cfg, gen, basis, out, device, loop="sim", on_write=on_write)
    learner.track("evals.csv", evals)
    schedule = Schedule.start(cfg)
    extra = learner.resume()
    c = learner.counters
    if extra is not None:
        schedule = Schedule.restored(cfg, extra["schedule"])
        if schedule.finished(c.env_steps, cfg.total_env_steps):
            learner.close()
            return out  # a finished run: nothing to redo, nothing to log
        learner.write("resume", {"time/resumed_at_env_steps": c.env_steps})

    venv = make_vector_env(
        cfg.task,
        cfg.n_envs,
        gen.normalization,
        chunk_horizon=H,
        end_on_success=cfg.end_on_success,
        **camera_options(gen, cfg.env_options()),
    )
    if started is not None:
        started()  # resumed and the workers are up: from here a failure is not a refusal
    lenv = LatentVectorEnv(venv, learner.latent)
    run_eval = _Evaluations(cfg, gen)

    def reset_workers():
        # reseeded from the number of cuts so far: a resumed run restarts exactly here
        return lenv.reset(seed=derive_seed(cfg.seed, "train-env", schedule.resets))[0]

    # the frozen base is evaluated once per run, before its first vector step (never on resume)
    base_pending = cfg.eval_base and extra is None and not (out / "base_eval.json").exists()
    bar = None
    with workers_closed(lambda: (lenv, *run_eval.envs)):
        try:
            if c.env_steps < cfg.total_env_steps and cfg.progress:
                from pss.experiments.cost import estimate_cost, print_estimate

                pending = base_pending and shared.pending()
                print_estimate(
                    estimate_cost(
                        cfg, gen, device, run_eval.venv(), c.env_steps, schedule.next_eval,
                        base_pending=pending,
                    ),
                    cfg,
                    device,
                )  # fmt: skip
            bar = run_eval.bar = progress_bar(
                total=cfg.total_env_steps,
                initial=min(c.env_steps, cfg.total_env_steps),
                unit="step",
                desc=cfg.name,
                disable=not cfg.progress,
            )
            if base_pending:
                with shared:  # another run of the sweep may have evaluated the same base
                    if shared.result is None:
                        base = run_eval(generator_policy(gen, eval_seeds(cfg, 0)[1]), 0)
                        shared.publish(base.to_dict(), computed_in=f"{out.parent.name}/{out.name}")
                    write_json(out / "base_eval.json", shared.result)
                hook("base")

            t_start = time.time() - schedule.wall
            last_eval = float("nan")
            lines = _TrainLines(cfg, learner, H, schedule.ep_success)
            obs = reset_workers()
            if extra is None:
                _first_lines(cfg, learner, out, obs, H, device)
            dirty = False  # steps taken since the last checkpoint
            while True:
                stopping.check()  # a stop signal swallowed where it landed is raised here
                if schedule.due(c.env_steps):
                    last_eval = _evaluation(
                        cfg, learner, schedule, evals, run_eval, hook, out,
                        time.time() - t_start, lines.ep_success,
                    )  # fmt: skip
                    dirty = False
                    obs = reset_workers()  # the episodes in flight are cut at an evaluation
                    bar.set_postfix_str(f"success {last_eval:.2f}")
                if c.env_steps >= cfg.total_env_steps:
                    break
                # act, step, final observation, store, update, log
                act = learner.act(obs)
                nxt, r_sum, term, trunc, info = lenv.step(act)
                ended = episode_ends(term, trunc)
                steps = info["steps"]
                learner.observe(
                    obs,
                    act,
                    shaped_reward(cfg, r_sum, steps),
                    final_observations(nxt, info, ended),
                    term | (trunc & cfg.time_limit_terminal),
                    env_steps=int(steps.sum()),
                    episodes_ended=int(ended.sum()),
                    noise=info["noise"],  # kept only where a re-probe re-expresses actions
                )
                dirty = True
                lines.ended(info, ended)
                obs = nxt
                bar.update(int(steps.sum()))
                learner.update()
                rate = lines.maybe_write(time.time() - t_start)
                if rate is not None:
                    bar.set_postfix_str(f"success {last_eval:.2f}, {rate:.0f} steps/s")
            if dirty:
                # the segment after the last evaluation: checkpointed, so the run is final and a
                # rerun (or `pss eval RUN_DIR`) sees its last actor; an extended budget resumes
                # from here with freshly reseeded workers
                schedule.checkpointed(time.time() - t_start)
                schedule.ep_success = lines.ep_success
                learner.checkpoint({"schedule": schedule.to_dict()})
        finally:
            if bar is not None:
                bar.close()
            learner.close()
    if (out / "evals.csv").exists():
        plot_curves(
            {f"{cfg.mode} ({cfg.family})": out / "evals.csv"}, out / "curve.png", title=cfg.name
        )
    return out


def _evaluate_actor(cfg: TrainConfig, learner, index: int, run_eval) -> tuple[EvalResult, dict]:
    """The ``index``-th evaluation of the learner's actor by ``cfg.eval_policy``: the result that
    evals.csv records, and the diagnostics logged beside it (the critic's value against the
    episodes' returns for a stochastic evaluation; the mean action's success with ``both``)."""
    seed = eval_seeds(cfg, index)[1]
    mean_only = cfg.eval_policy == "mean"
    policy = learner.policy.fork(seed, deterministic=mean_only)
    if mean_only:
        return run_eval(policy, index), {}
    check = ValueCheck(
        policy,
        learner.sac.critic,
        learner.sac.alpha * float(cfg.sac.backup_entropy),  # the temperature the target uses
        cfg.sac.gamma,
        reward_shaping(cfg),
        success_tail=not cfg.end_on_success,
    )
    res = run_eval(check, index, on_step=check.on_step)
    diagnostics = check.summary()
    if cfg.eval_policy == "both":
        mean = run_eval(learner.policy.fork(seed, deterministic=True), index)
        diagnostics["eval/mean_action_success_rate"] = mean.success_rate
    return res, diagnostics


def run_train_command(cfg: TrainConfig) -> None:
    """``pss train PRESET``: train (or only estimate), then name the run folder."""
    out = train(cfg)
    if not cfg.estimate_only:
        print(f"run folder: {out}")
