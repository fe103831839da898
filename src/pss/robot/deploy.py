"""Latency-aware asynchronous deployment (paper Sec. IV; docs/robot.md).

While the robot executes, an inference worker queries the policy from the newest observation;
returned chunks go into the :class:`~pss.robot.aggregation.TemporalAggregator` on one integer
control-step clock (points whose time has passed are dropped, the rest aggregated), and every
control step the robot executes the aggregated command -- or holds when none covers that step.
Latency is tracked over a window. Chunks computed before a reset (an older episode epoch) are
dropped. Every dropped observation or chunk is logged with its reason (LeRobot users found
silent drops hard to debug). A dead policy ends the session in HOLD.

Two workers share one interface: :class:`VirtualWorker` (simulation on a virtual clock: the
chunk is computed at once and *arrives* after the latency the model draws) and
:class:`ThreadWorker` (real time: the query runs on a thread).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pss.errors import PSSError
from pss.learning.policy import SteeringPolicy
from pss.observation import copied, with_batch_axis
from pss.remote.faults import InferenceTimeout
from pss.robot.aggregation import TemporalAggregator
from pss.robot.clock import Clock
from pss.robot.interface import Operator, Outcome, Robot, check_observation
from pss.robot.policy import TimedPolicy
from pss.robot.state_machine import SessionFault
from pss.utils.common import JsonlLog, progress_bar
from pss.utils.stats import wilson_interval

NoiseFn = Callable[[np.ndarray], torch.Tensor]
"""``state [obs_dim] -> w [D]``: the steering (actor + latent map) or the prior."""


@dataclass
class Result:
    chunk: np.ndarray | None
    """None when the query timed out (the robot asks again)."""
    t_obs: float
    epoch: int
    chunk_id: int
    t_submit: float
    t_arrive: float
    """When the chunk arrived, or when the query was given up on."""

    @property
    def timed_out(self) -> bool:
        return self.chunk is None


class VirtualWorker:
    """Simulated inference on a virtual clock (no thread: arrival times are computed)."""

    def __init__(self, policy: TimedPolicy, clock: Clock) -> None:
        self.policy, self.clock = policy, clock
        self.pending: list[Result] = []
        self.error: BaseException | None = None

    def submit(
        self, state: np.ndarray, w: torch.Tensor, t_obs: float, epoch: int, chunk_id: int
    ) -> None:
        now = self.clock.now()
        try:
            chunk, lat = self.policy.compute(state, w)
        except InferenceTimeout:  # given up on after the timeout: the robot asks again then
            self.pending.append(
                Result(None, t_obs, epoch, chunk_id, now, now + self.policy.timeout_s)
            )
            return
        except PSSError as e:
            self.error = e
            return
        self.pending.append(Result(chunk, t_obs, epoch, chunk_id, now, now + lat))

    def poll(self) -> list[Result]:
        now = self.clock.now()
        ready = [r for r in self.pending if r.t_arrive <= now + 1e-9]
        self.pending = [r for r in self.pending if r.t_arrive > now + 1e-9]
        return sorted(ready, key=lambda r: r.t_arrive)

    @property
    def in_flight(self) -> int:
        return len(self.pending)

    def close(self) -> None:
        self.pending.clear()


class ThreadWorker:
    """Real-time inference: each query runs on its own thread; results are collected by poll."""

    def __init__(self, policy: TimedPolicy, clock: Clock) -> None:
        self.policy, self.clock = policy, clock
        self._done: list[Result] = []
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self.error: BaseException | None = None

    def submit(
        self, state: np.ndarray, w: torch.Tensor, t_obs: float, epoch: int, chunk_id: int
    ) -> None:
        t_submit = self.clock.now()

        def go() -> None:
            try:
                chunk, _ = self.policy.query(state, w)  # query waits out a simulated latency
            except InferenceTimeout:  # query waited out the timeout: the robot asks again
                with self._lock:
                    self._done.append(
                        Result(None, t_obs, epoch, chunk_id, t_submit, self.clock.now())
                    )
                return
            except BaseException as e:  # noqa: BLE001 - surfaced by the control loop
                self.error = e
                return
            with self._lock:
                self._done.append(Result(chunk, t_obs, epoch, chunk_id, t_submit, self.clock.now()))

        th = threading.Thread(target=go, name="pss-inference", daemon=True)
        self._threads = [t for t in self._threads if t.is_alive()] + [th]
        th.start()

    def poll(self) -> list[Result]:
        with self._lock:
            out, self._done = self._done, []
        return sorted(out, key=lambda r: r.t_arrive)

    @property
    def in_flight(self) -> int:
        return sum(t.is_alive() for t in self._threads)

    def close(self) -> None:
        for t in self._threads:
            t.join(timeout=5.0)


@dataclass(frozen=True)
class DeployConfig:
    episodes: int = 50
    max_in_flight: int = 1
    """Queries in flight at once (1: one worker querying back to back)."""
    temperature: float = 5.0
    """Aggregation weights exp(temperature * cos)."""
    gripper_dims: tuple[int, ...] | None = None
    """Left out of the cosine and the average (default: the last action dimension)."""
    latency_window: int = 20
    hold_timeout_s: float = 10.0
    """Longest the robot holds waiting for a fresh chunk before the episode is abandoned
    (failure); an inference timeout (the policy's, 2 s by default) is retried within it."""
    aggregate: bool = True
    """Temporal aggregation of overlapping predictions (False: the newest chunk's point only,
    the ablation)."""
    progress: bool = False
    """A progress bar over the episodes (on stderr)."""


@dataclass
class DeployStats:
    outcomes: list[str] = field(default_factory=list)
    gaps: list[int] = field(default_factory=list)
    """Length (control steps) of every hold between two commands, first chunk excluded."""
    latencies: list[float] = field(default_factory=list)
    ess: list[float] = field(default_factory=list)
    passed_points: int = 0
    stale_chunks: int = 0
    commands: int = 0
    first_waits: list[int] = field(default_factory=list)
    """Control steps each episode held before its first command (the first chunk's latency)."""
    timeouts: int = 0
    """Queries given up on after the inference timeout (and asked again)."""
    jerk: list[float] = field(default_factory=list)
    """Per episode: mean squared jerk of the executed commands (third difference of the
    normalized, non-gripper command per control step)."""
    stopped: str | None = None
    """Why the deployment stopped early (a fault), or None."""

    def summary(self) -> dict[str, Any]:
        n = len(self.outcomes)
        s = sum(o == "success" for o in self.outcomes)
        lo, hi = wilson_interval(s, n) if n else (0.0, 1.0)
        gaps = [g for g in self.gaps if g > 0]
        return {
            "episodes": n,
            "successes": s,
            "success_rate": s / n if n else float("nan"),
            "ci_low": lo,
            "ci_high": hi,
            "commands": self.commands,
            "idle_gaps": len(gaps),
            "largest_gap_steps": max(gaps, default=0),
            "mean_latency_s": float(np.mean(self.latencies)) if self.latencies else float("nan"),
            "mean_ess": float(np.mean(self.ess)) if self.ess else float("nan"),
            "passed_points": self.passed_points,
            "stale_chunks": self.stale_chunks,
            "episodes_without_motion": sum(1 for w in self.first_waits if w < 0),
            "largest_first_wait_steps": max((abs(w) for w in self.first_waits), default=0),
            "ess_hist": _hist(self.ess),
            "latency_hist": _hist(self.latencies),
            "timeouts": self.timeouts,
            "mean_squared_jerk": float(np.mean(self.jerk)) if self.jerk else float("nan"),
            "stopped": self.stopped,
        }


def mean_squared_jerk(commands: list[np.ndarray], keep: np.ndarray) -> float | None:
    """Mean over steps and dimensions of the squared third difference of ``commands [T, A]``
    (the ``keep`` dimensions), or None for fewer than 4 commands."""
    if len(commands) < 4:
        return None
    a = np.asarray(commands, np.float64)[:, keep]
    return float(np.mean(np.diff(a, n=3, axis=0) ** 2))


def _hist(x: list[float]) -> dict[str, list[float]]:
    if not x:
        return {}
    counts, edges = np.histogram(np.asarray(x), bins=10)
    return {"counts": counts.tolist(), "edges": edges.tolist()}


def run_deployment(
    robot: Robot,
    operator: Operator,
    clock: Clock,
    policy: TimedPolicy,
    noise: NoiseFn,
    cfg: DeployConfig,
    log_path: str | Path,
    worker: VirtualWorker | ThreadWorker | None = None,
) -> DeployStats:
    """Run ``cfg.episodes`` episodes of asynchronous deployment; returns the statistics."""
    log = JsonlLog(log_path)
    worker = worker or (
        VirtualWorker(policy, clock) if clock.virtual else ThreadWorker(policy, clock)
    )
    spec = robot.spec
    agg = TemporalAggregator(
        spec.action_dim, spec.waypoint_s, cfg.gripper_dims, cfg.temperature, cfg.aggregate
    )
    stats = DeployStats()
    try:
        _deploy(robot, operator, clock, noise, cfg, log, worker, agg, stats)
    except BaseException as e:  # a fault, a robot error, Ctrl-C: deploy.json says what ran
        stats.stopped = str(e).splitlines()[0] if str(e) else type(e).__name__
        e.stats = stats  # type: ignore[attr-defined]
        raise
    finally:
        worker.close()
    return stats


def _deploy(robot, operator, clock, noise, cfg, log, worker, agg, stats) -> None:
    spec = robot.spec
    window: deque[float] = deque(maxlen=cfg.latency_window)
    chunk_id = 0
    keep = ~agg.gripper

    def ev(**kw: Any) -> None:
        log.write(t=clock.now(), **kw)

    bar = progress_bar(total=cfg.episodes, desc="deploy", unit="episode", disable=not cfg.progress)
    with robot, bar:
        for episode in range(cfg.episodes):
            operator.reset(robot, episode)
            epoch = episode + 1
            agg.start_episode(epoch, clock.now())
            ev(event="episode", episode=episode, epoch=epoch)
            waypoints, gap, started, last_seq, last_fresh = 0, 0, False, None, clock.now()
            executed: list[np.ndarray] = []
            outcome: Outcome | None = None
            while outcome is None:
                step = round(agg.step_of(clock.now()))
                for r in worker.poll():
                    if r.timed_out:
                        stats.timeouts += 1
                        ev(event="timeout", chunk=r.chunk_id, after_s=r.t_arrive - r.t_submit)
                        continue  # the worker is free again: the next pass asks anew
                    res = agg.add_chunk(r.chunk, r.t_obs, r.epoch, r.chunk_id, step)
                    window.append(r.t_arrive - r.t_submit)
                    stats.latencies.append(r.t_arrive - r.t_submit)
                    stats.passed_points += res["passed"]
                    stats.stale_chunks += res["stale_epoch"]
                    if res["stale_epoch"]:
                        ev(
                            event="drop_chunk",
                            reason="computed before the reset",
                            chunk=r.chunk_id,
                            epoch=r.epoch,
                        )
                    elif res["passed"]:
                        ev(
                            event="drop_points",
                            reason="intended time passed",
                            chunk=r.chunk_id,
                            n=res["passed"],
                        )
                    if res["added"]:
                        last_fresh = clock.now()
                if worker.error is not None:
                    robot.hold()
                    ev(event="fault", reason=str(worker.error))
                    raise SessionFault(
                        f"robot holding: deployment inference failed in episode {episode}: {worker.error}"
                    )
                if worker.in_flight < cfg.max_in_flight:
                    ob = robot.observe()
                    try:  # a frame or state that breaks the robot's spec holds it, named
                        check_observation(spec, ob)
                    except PSSError as e:
                        robot.hold()
                        ev(event="fault", reason=str(e))
                        raise SessionFault(f"robot holding in episode {episode}: {e}") from None
                    if last_seq is not None and ob.seq == last_seq and worker.in_flight > 0:
                        ev(event="drop_obs", reason="stale (same sequence number)", seq=ob.seq)
                    else:
                        last_seq = ob.seq
                        worker.submit(ob.state, noise(ob.state), ob.time, epoch, chunk_id)
                        chunk_id += 1
                cmd = agg.command(step)
                if cmd is None:
                    robot.hold()
                    gap += 1
                    if clock.now() - last_fresh > cfg.hold_timeout_s:
                        ev(event="hold_timeout", episode=episode, after_s=clock.now() - last_fresh)
                        outcome = Outcome.FAILURE
                        break
                    clock.sleep(spec.waypoint_s)
                    continue
                if started:
                    stats.gaps.append(gap)
                else:
                    stats.first_waits.append(gap)
                started, gap = True, 0
                executed.append(robot.execute(cmd.action))
                stats.commands += 1
                stats.ess.append(cmd.ess)
                waypoints += 1
                outcome = operator.label(robot, episode, waypoints)
                if outcome is None and waypoints >= spec.max_waypoints:
                    outcome = Outcome.FAILURE
            robot.hold()
            if not started:
                stats.first_waits.append(-gap)  # never moved: every chunk arrived too late
            elif gap:
                stats.gaps.append(gap)
            stats.outcomes.append(outcome.value)
            bar.update(1)
            bar.set_postfix(success=f"{stats.outcomes.count('success') / len(stats.outcomes):.2f}")
            msj = mean_squared_jerk(executed, keep)
            if msj is not None:
                stats.jerk.append(msj)
            ev(
                event="label",
                episode=episode,
                outcome=outcome.value,
                waypoints=waypoints,
                latency_window_s=float(np.mean(window)) if window else None,
            )


def prior_noise(dim: int, seed: int) -> NoiseFn:
    """The frozen base: ``w ~ N(0, I)`` from its own stream."""
    g = torch.Generator().manual_seed(seed)
    return lambda state: torch.randn(dim, generator=g)


def steering_noise(actor, latent, seed: int, deterministic: bool = False) -> NoiseFn:
    """The adapted policy: ``w = V_k z + V_perp eps`` with ``z`` from the trained actor, through
    the one :class:`~pss.learning.policy.SteeringPolicy` (its actor stream seeded by ``seed``,
    the complement from ``latent``'s own stream)."""
    policy = SteeringPolicy(
        actor,
        latent,
        torch.Generator(device=next(actor.parameters()).device).manual_seed(seed),
        deterministic,
    )
    return lambda state: policy.noise(with_batch_axis(copied(state)))[0]
