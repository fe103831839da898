"""The robot learning loop of the paper (Sec. IV) around the shared learner (docs/robot.md).

Phases, in order, for every episode::

    RESET  (the operator resets the scene)  ||  UPDATE (SAC pays its update debt, bounded)
      \\__ join barrier (with a timeout) __/     (overlap off: RESET, then UPDATE, then the barrier)
    READY  (the updated actor is swapped in, atomically)
    INFER  (robot stationary: z -> w = V_k z + V_perp eps -> chunk)  ⇄  EXECUTE (waypoints,
           then settle before s' is recorded)  ... until the operator labels the episode
    LABEL  (success / failure / abort, only at the boundary; the episode's blocks enter the
           replay now, or not at all when aborted)

One replay entry is one completed query block and stores the z that executed; its reward is the
learning layer's formula (``pss.learning.rewards``) with a labelled success counting 1 per
waypoint of the last block. UPDATE runs on a thread concurrently with RESET; READY waits for
both, so an episode never starts with a half-updated actor. Any fault -- a learner that raises
or outlasts the barrier, a policy that dies or times out, a robot that cannot give a fresh
observation -- puts the robot in HOLD, is logged, and ends the session with
:class:`SessionFault` (``pss robot train`` exits 2 with its one line).

Checkpoints (after every LABEL and after every barrier) hold the learner and the session's own
state: counters, the acting stream, and whatever the clock, robot, operator and policy can save
(a virtual clock's time, a simulator's random streams). A resume continues from the last one;
when that was taken after a reset and the robot can restore its scene (a simulator), the scene
is put back as it was, otherwise the operator resets it again. ``session.jsonl`` (one JSON line
per phase event) is cut back to what the checkpoint covers, and a ``RESUME`` line marks each
attempt, so ``pss robot report`` sees every episode once.

On a virtual clock the session is a pure function of its seed: learning is charged to the clock
from a stated cost model (``update_cost_s`` per gradient step), never from how long the updates
really took, and ``max_update_s`` bounds the charged time. The measured durations are kept apart,
in ``updates.jsonl`` (one line per UPDATE), which ``pss robot report`` reads beside the log.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pss.errors import PSSError
from pss.learning.learner import Learner
from pss.learning.policy import SteeringPolicy
from pss.learning.rewards import RewardShaping
from pss.observation import with_batch_axis
from pss.robot.clock import DEFAULT_UPDATE_COST_S, Clock
from pss.robot.interface import Operator, Outcome, Robot, check_observation
from pss.robot.policy import TimedPolicy
from pss.utils.common import JsonlLog, derive_seed


class SessionFault(PSSError):
    """The session stopped with the robot in HOLD; the message says why."""


@dataclass(frozen=True)
class SessionConfig:
    episodes: int = 100
    """Episodes to run in this session (counted over resumes)."""
    waypoints_per_block: int | None = 5
    """Waypoints executed per training query (the paper: 5); at most the chunk's length H.
    None: the whole chunk."""
    max_updates_per_reset: int | None = None
    """Upper bound on gradient steps in one UPDATE (default: the whole debt)."""
    max_update_s: float = 30.0
    """Upper bound on the wall time of one UPDATE."""
    barrier_timeout_s: float = 60.0
    """The longest READY waits for the learner after the reset; beyond it the robot holds."""
    fresh_obs_retries: int = 3
    """A stale observation is asked again this many times (waiting one waypoint each)."""
    reward: RewardShaping = field(default_factory=RewardShaping)
    """The learning layer's reward formula (the run's reward offset and scale)."""
    seed: int = 0
    progress: bool = False
    """A progress bar over the labelled episodes (with the success rate so far)."""
    overlap: bool = True
    """Learn while the operator resets the scene (the paper); False: the overlap-disabled
    timing control, which starts the update once the reset has finished, all else equal."""
    update_cost_s: float = DEFAULT_UPDATE_COST_S
    """On a virtual clock: seconds charged per SAC gradient step (the cost model that keeps a
    virtual session a pure function of its seed); a real clock charges what really passes."""


@dataclass
class Block:
    obs: np.ndarray
    z: np.ndarray
    reward: float
    next_obs: np.ndarray
    waypoints: int


def _state(obj: Any) -> dict[str, Any] | None:
    return obj.state() if hasattr(obj, "state") else None


def _load_state(obj: Any, st: dict[str, Any] | None) -> None:
    if st is not None and hasattr(obj, "load_state"):
        obj.load_state(st)


class TrainingSession:
    """Drive ``robot`` with the ``learner``'s actor through ``policy`` (the frozen decoder)."""

    def __init__(
        self,
        robot: Robot,
        operator: Operator,
        clock: Clock,
        learner: Learner,
        policy: TimedPolicy,
        cfg: SessionConfig,
        run_dir: str | Path,
    ) -> None:
        self.robot, self.operator, self.clock = robot, operator, clock
        self.learner, self.policy, self.cfg = learner, policy, cfg
        self.run_dir = Path(run_dir)
        # on a virtual clock its times are the clock's only, so the log is a function of the seed
        self.log = JsonlLog(self.run_dir / "session.jsonl", stamp=not clock.virtual)
        learner.track("session.jsonl", self.log)
        # measured update durations: kept out of session.jsonl, whose virtual times they would
        # otherwise make depend on the machine
        self.measured = JsonlLog(self.run_dir / "updates.jsonl")
        learner.track("updates.jsonl", self.measured)
        self.phase = "IDLE"
        self.episode = 0
        """Labelled episodes (an aborted one does not count and is redone)."""
        self.attempt = 0
        """Episodes started, aborted ones included (what the operator resets for)."""
        self.successes = 0
        self.outcomes: list[str] = []
        self.last_latency = 0.0
        # the session's steering policy: a snapshot of the actor (swapped at READY), its own
        # sampling stream, and the learner's latent map (whose complement stream training uses)
        self.steering = SteeringPolicy(
            learner.actor_snapshot(),
            learner.latent,
            torch.Generator(device=learner.device).manual_seed(
                derive_seed(cfg.seed, "robot-actor")
            ),
        )
        self._learn_thread: threading.Thread | None = None
        self._learn_error: BaseException | None = None
        self._learn_result: dict[str, float] = {}
        self._stop_learning = threading.Event()
        self._scene_ready = False
        self._why: str | None = None
        self.lock: Any = None
        self.changes: Any = None
        """The folder's :class:`~pss.utils.folders.FolderChanges`, committed once the resume
        succeeded: a refusal before that leaves the folder as it was."""
        """The session folder's :class:`~pss.utils.folders.RunLock` (released by run)."""

    # ---------------------------------------------------------------------------- logging
    def event(self, phase: str, **values: Any) -> None:
        self.phase = phase
        self.log.write(
            event="phase",
            phase=phase,
            t=self.clock.now(),
            episode=self.episode,
            attempt=self.attempt,
            **values,
        )

    def fault(self, why: str) -> SessionFault:
        self.robot.hold()
        self.event("HOLD", reason=why)
        return SessionFault(f"robot holding after a fault in episode {self.episode}: {why}")

    # ---------------------------------------------------------------------------- resume
    def resume(self) -> bool:
        """Continue from the last checkpoint (True) or start afresh (False)."""
        extra = self.learner.resume()
        if not extra:
            return False
        s = extra.get("session", {})
        self.episode, self.successes = int(s.get("episode", 0)), int(s.get("successes", 0))
        self.attempt = int(s.get("attempt", self.episode))
        self.outcomes = list(s.get("outcomes", []))
        if "act_rng" in s:
            self.act_rng.set_state(s["act_rng"])
        for name, obj in (
            ("clock", self.clock),
            ("robot", self.robot),
            ("operator", self.operator),
            ("policy", self.policy),
        ):
            _load_state(obj, s.get(name))
        self._scene_ready = bool(s.get("scene_ready", False))
        self.acting = self.learner.actor_snapshot()
        if not self.finished:  # a finished session's log stays ending in its DONE line
            self.event(
                "RESUME",
                from_episode=self.episode,
                owed_updates=self.learner.owed,
                scene_ready=self._scene_ready,
            )
        return True

    @property
    def finished(self) -> bool:
        """Every episode labelled and no update owed: a rerun has nothing to do."""
        return self.episode >= self.cfg.episodes and not self.learner.owed

    def checkpoint(self, scene_ready: bool) -> None:
        session: dict[str, Any] = {
            "episode": self.episode,
            "attempt": self.attempt,
            "successes": self.successes,
            "outcomes": self.outcomes,
            "act_rng": self.act_rng.get_state(),
            "scene_ready": scene_ready,
        }
        for name, obj in (
            ("clock", self.clock),
            ("robot", self.robot),
            ("operator", self.operator),
            ("policy", self.policy),
        ):
            st = _state(obj)
            if st is not None:
                session[name] = st
        self.learner.checkpoint({"session": session})

    # ---------------------------------------------------------------------------- learning
    def _update_limits(self) -> tuple[int | None, float | None]:
        """``(max steps, max real seconds)`` of one UPDATE. On a virtual clock the time bound is
        a step bound through the cost model, so how fast this machine is changes nothing."""
        steps, seconds = self.cfg.max_updates_per_reset, self.cfg.max_update_s
        if not self.clock.virtual:
            return steps, seconds
        if self.cfg.update_cost_s > 0:  # (a cost of 0: only --max-updates-per-reset bounds)
            cap = int(seconds / self.cfg.update_cost_s + 1e-9)  # 0.3 / 0.1 is 2.999...: 3 steps
            steps = cap if steps is None else min(steps, cap)
        return steps, None

    def _learn(self) -> None:
        t0 = time.perf_counter()
        try:
            max_steps, max_seconds = self._update_limits()
            n = self.learner.update(max_steps, max_seconds, stop=self._stop_learning)
            self._learn_result = {"updates": n, "measured_s": time.perf_counter() - t0}
        except BaseException as e:  # surfaced at the barrier
            self._learn_error = e

    def _start_update(self) -> float:
        self._learn_error, self._learn_result = None, {}
        self._stop_learning.clear()
        self._learn_thread = threading.Thread(target=self._learn, name="pss-learner", daemon=True)
        t0 = time.perf_counter()
        self._learn_thread.start()
        return t0

    def _barrier(self, t_real0: float, t_learn0: float, phase: str = "UPDATE") -> None:
        """READY only after both the reset and the update are done (or a fault).

        ``t_learn0``: the clock time the update started (the start of RESET with overlap, its
        end without). ``barrier_wait_s`` is what the robot waited for the learner once the
        reset was over: on a virtual clock the update's charged time past the reset, on a real
        clock the time the join really took."""
        t_ready = self.clock.now()  # the reset is over (or there was none)
        th = self._learn_thread
        assert th is not None
        # a virtual clock times the learner by its charged cost, below, never by real seconds:
        # a slower machine must not turn into a barrier fault
        th.join(
            timeout=None
            if self.clock.virtual
            else max(0.0, self.cfg.barrier_timeout_s - (time.perf_counter() - t_real0))
        )
        if th.is_alive():
            # stop the learner at its next chunk boundary before holding: the process must not
            # end with the learner thread inside torch; the partial update is never checkpointed
            self._stop_learning.set()
            th.join()
            raise self.fault(self._barrier_timeout_reason())
        if self._learn_error is not None:
            e = self._learn_error
            if isinstance(e, KeyboardInterrupt):
                raise e
            raise self.fault(f"the learner raised {type(e).__name__}: {e}") from e
        n, measured = self._learn_result["updates"], self._learn_result["measured_s"]
        if self.clock.virtual:
            update_s = n * self.cfg.update_cost_s  # the cost model, not the measured time
            wait = max(0.0, t_learn0 + update_s - t_ready)
            if wait > self.cfg.barrier_timeout_s:
                raise self.fault(self._barrier_timeout_reason())
            self.clock.sleep(wait)
        else:
            update_s, wait = measured, max(0.0, self.clock.now() - t_ready)
        self.event(
            phase, updates=n, update_s=update_s, barrier_wait_s=wait, owed_after=self.learner.owed
        )
        self.measured.write(
            phase=phase,
            episode=self.episode,
            attempt=self.attempt,
            updates=n,
            measured_s=measured,
            charged_s=update_s,
            overlap=self.cfg.overlap,
        )

    def _barrier_timeout_reason(self) -> str:
        return (
            f"the learner did not finish within the {self.cfg.barrier_timeout_s:.1f} s "
            "barrier timeout; rerun with a larger --barrier-timeout-s to continue"
        )

    # ---------------------------------------------------------------------------- acting
    def _fresh_observation(self, last_seq: int | None):
        for _ in range(self.cfg.fresh_obs_retries + 1):
            ob = self.robot.observe()
            try:  # an adapter's frame or state that breaks its spec holds the robot, named
                check_observation(self.robot.spec, ob)
            except PSSError as e:
                raise self.fault(str(e)) from None
            if last_seq is None or ob.seq > last_seq:
                return ob
            self.event("STALE_OBS", seq=ob.seq)
            self.clock.sleep(self.robot.spec.waypoint_s)
        raise self.fault(
            f"no fresh observation after {self.cfg.fresh_obs_retries} retries (seq {last_seq})"
        )

    @property
    def acting(self):
        """The actor snapshot the session acts with (replaced whole at READY)."""
        return self.steering.actor

    @acting.setter
    def acting(self, actor) -> None:
        self.steering.actor = actor

    @property
    def act_rng(self) -> torch.Generator:
        return self.steering.actor_rng

    def _latent(self, state: np.ndarray | dict) -> np.ndarray:
        """``z [k or D]`` at ``state [o]`` (or a dict of named features): the prior during the
        warm-up, then the snapshot's."""
        if self.learner.warming_up:
            return self.learner.act(with_batch_axis(state))[0]
        return self.steering.latent_action(with_batch_axis(state))[0].cpu().numpy()

    def _episode(self) -> tuple[Outcome, list[Block], bool]:
        """INFER ⇄ EXECUTE until the operator labels the episode; returns its blocks."""
        blocks: list[Block] = []
        waypoints, last_seq = 0, None
        spec = self.robot.spec
        per_block = self.cfg.waypoints_per_block or self.policy.horizon
        if per_block > self.policy.horizon:
            raise PSSError(
                f"field 'waypoints_per_block' is {per_block}, but the base's chunks hold "
                f"{self.policy.horizon} actions; pass --waypoints-per-block {self.policy.horizon} "
                "or a base with a longer chunk"
            )
        ob = self._fresh_observation(None)
        while True:
            if not self.robot.is_stationary():
                raise self.fault("a training query needs a stationary robot")
            t0 = self.clock.now()
            z = self._latent(ob.state)
            w = self.learner.noise(z[None], with_batch_axis(ob.state))[0]
            try:
                chunk, latency = self.policy.query(ob.state, w)
            except PSSError as e:
                raise self.fault(f"inference failed: {e}") from e
            self.last_latency = latency
            self.event("INFER", dt=self.clock.now() - t0, latency_s=latency, obs_seq=ob.seq)
            t0 = self.clock.now()
            n = min(per_block, len(chunk), spec.max_waypoints - waypoints)
            for a in chunk[:n]:
                self.robot.execute(a)
            motion = self.clock.now() - t0
            t1 = self.clock.now()
            self.robot.settle()
            waypoints += n
            self.event(
                "EXECUTE",
                dt=self.clock.now() - t0,
                motion_s=motion,
                settle_s=self.clock.now() - t1,
                waypoints=n,
            )
            t0 = self.clock.now()
            last_seq = ob.seq
            nxt = self._fresh_observation(last_seq)
            outcome = self.operator.label(self.robot, self.attempt, waypoints)
            truncated = outcome is None and waypoints >= spec.max_waypoints
            raw = float(n) if outcome is Outcome.SUCCESS else 0.0
            reward = float(self.cfg.reward(raw, n))
            blocks.append(Block(ob.state, z, reward, nxt.state, n))
            self.event("OBSERVE", dt=self.clock.now() - t0, obs_seq=nxt.seq)
            if outcome is not None or truncated:
                self._why = (
                    getattr(self.robot, "failed", None) if outcome is Outcome.FAILURE else None
                )
                return (outcome or Outcome.FAILURE), blocks, truncated
            ob = nxt

    # ---------------------------------------------------------------------------- the loop
    def run(self) -> dict[str, Any]:
        """Run (or continue) the session until ``cfg.episodes`` episodes are labelled."""
        from pss.utils.common import progress_bar

        try:
            resumed = self.resume()
            if self.changes is not None:
                self.changes.commit()
            if resumed and self.finished:
                # already finished: nothing to do, nothing to log
                return {
                    "episodes": self.episode,
                    "successes": self.successes,
                    "outcomes": self.outcomes,
                }
            bar = progress_bar(
                total=self.cfg.episodes,
                initial=self.episode,
                desc="robot session",
                unit="episode",
                disable=not self.cfg.progress,
            )
            try:
                self._run(bar, restore=resumed and self._scene_ready)
            finally:
                bar.close()
            self.event("DONE", successes=self.successes)
            # the manifest covers the DONE line, so a rerun's resume does not cut it back
            self.checkpoint(scene_ready=False)
            return {
                "episodes": self.episode,
                "successes": self.successes,
                "outcomes": self.outcomes,
            }
        finally:
            self.learner.close()
            if self.lock is not None:
                self.lock.release()

    def _run(self, bar, restore: bool) -> None:
        with self.robot:
            while self.episode < self.cfg.episodes:
                if restore and hasattr(self.operator, "restore"):
                    # resumed after this episode's reset and update: put the scene back as the
                    # reset left it (a simulator can; a real operator resets again instead)
                    self.operator.restore(self.robot, self.attempt)
                    self.event("RESTORE")
                else:
                    # RESET || UPDATE (or RESET, then UPDATE: the control), the barrier, READY
                    t_clock0 = self.clock.now()
                    if self.cfg.overlap:
                        t_real0 = self._start_update()
                    self.event("RESET_START", owed_updates=self.learner.owed)
                    self.operator.reset(self.robot, self.attempt)
                    self.event("RESET", dt=self.clock.now() - t_clock0)
                    t_learn0 = t_clock0
                    if not self.cfg.overlap:
                        t_real0, t_learn0 = self._start_update(), self.clock.now()
                    self._barrier(t_real0, t_learn0)
                    self.checkpoint(scene_ready=True)
                restore = False
                self.acting = self.learner.actor_snapshot()  # the swap: one reference assignment
                self.event("READY", updates=self.learner.sac.updates)
                outcome, blocks, truncated = self._episode()
                self.robot.hold()
                self.attempt += 1
                self._label(outcome, blocks, truncated)
                bar.n = self.episode
                bar.set_postfix_str(
                    f"success {self.successes / max(self.episode, 1):.2f}, updates {self.learner.sac.updates:,}"
                )
                bar.update(0)
            # pay what the last episode owes, so the saved actor has learned from it
            t_real0, t_learn0 = self._start_update(), self.clock.now()
            self._barrier(t_real0, t_learn0, phase="FINAL_UPDATE")
            self.checkpoint(scene_ready=False)

    def _label(self, outcome: Outcome, blocks: list[Block], truncated: bool) -> None:
        t0 = self.clock.now()
        if outcome is Outcome.ABORT:
            self.event("LABEL", outcome="abort", blocks=len(blocks), stored=0, dt=0.0)
            self.checkpoint(scene_ready=False)
            return  # the partial episode never reaches the replay; another episode replaces it
        for i, b in enumerate(blocks):
            last = i == len(blocks) - 1
            terminal = last and not truncated  # success, or a failure the operator declared
            self.learner.observe(
                with_batch_axis(b.obs),
                b.z[None],
                np.array([b.reward]),
                with_batch_axis(b.next_obs),
                np.array([float(terminal)]),
                env_steps=b.waypoints,
                episodes_ended=int(last),
            )
        self.successes += int(outcome is Outcome.SUCCESS)
        self.outcomes.append(outcome.value)
        self.event(
            "LABEL",
            outcome=outcome.value,
            truncated=truncated,
            reason=self._why if outcome is Outcome.FAILURE and not truncated else None,
            blocks=len(blocks),
            stored=len(blocks),
            waypoints=sum(b.waypoints for b in blocks),
            dt=self.clock.now() - t0,
        )
        self.episode += 1
        self.learner.write(
            "robot",
            {"robot/success": float(outcome is Outcome.SUCCESS), "robot/episode": self.episode},
        )
        self.checkpoint(scene_ready=False)
