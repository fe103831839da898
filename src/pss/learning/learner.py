"""The learner: the one object that owns what learning is, for both loops (docs/design.md).

It holds the SAC agent, the replay, the latent map (and so the steering basis and the bound),
typed counters, named seed streams, the run folder's metric writers, and the checkpoint it
resumes from. Two loops drive it in CleanRL's order -- act, step, store, update, log -- and stay
thin:

- the simulated runner (``pss.experiments.runner``) calls :meth:`Learner.act` once per vector
  step, :meth:`Learner.observe` after the step, and pays the update debt at once
  (:meth:`Learner.update`);
- the robot session (``pss.robot.state_machine``) calls :meth:`Learner.act` once per synchronous
  training query, :meth:`Learner.observe` once per completed block, and pays the debt only while
  the operator resets the scene (``update(max_steps=..., max_seconds=...)``), so control never
  waits for learning.

A *step* of the learner is one :meth:`observe` call: a vector step of ``n_envs`` transitions in
simulation, one block (one transition) on the robot. Past the warm-up every step adds
``gradient_steps_per_step`` to the update debt; the builder converts the config's rate into the
loop's unit (docs/learning.md).

Checkpoints publish as one unit (docs/run-folder.md)::

    checkpoints/replay-<n>.npz   the replay buffer as of checkpoint n (written first)
    checkpoints/latest.pt        the manifest, written last by one rename: SAC (networks,
                                 optimizers, temperature, RNG), counters, RNG streams, the
                                 loop's own state (``extra``), the replay file it belongs to, and
                                 how many lines of each tracked log (metrics.jsonl, evals.csv,
                                 session.jsonl) it covers

A resume trusts only ``latest.pt``: it loads the replay file that names, cuts every tracked log
back to the recorded length, and deletes replay files no manifest names, so a kill at any moment
leaves nothing a resumed run would see twice. Everything is loaded with
``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from pss.errors import PSSError
from pss.generators.base import batch_size
from pss.learning.base_features import add_base_features
from pss.learning.policy import SteeringPolicy
from pss.learning.reprobe import Reprobe, reprobed_basis
from pss.observation import ObservationSpec
from pss.rl.replay import ReplayBuffer
from pss.rl.sac import SAC, SACConfig
from pss.steering.basis import SteeringBasis
from pss.steering.latent_map import LatentMap
from pss.utils.checkpoint import atomic_torch_save, safe_torch_load
from pss.utils.common import JsonlLog, derive_seed

RUN_FORMAT = "pss-run"
RUN_FORMAT_VERSION = 3
READABLE_VERSIONS = (2, 3)
"""Version 2 (one ``replay.npz``, no log lengths) is still read."""

WriteHook = Callable[[str], None]
"""Called after each checkpoint write with its name (``replay``, ``manifest``, ``cleanup``):
the tests' fault injection (a hook that raises is a kill at that boundary)."""


class TrackedLog(Protocol):
    """A log whose length a checkpoint records and a resume restores."""

    @property
    def lines(self) -> int: ...

    def truncate_lines(self, n: int) -> None: ...


@dataclass
class LearnerCounters:
    """What the learner has seen and done (saved with every checkpoint)."""

    env_steps: int = 0
    """Low-level actions executed on the learning path, over all workers."""
    steps: int = 0
    """``observe`` calls: vector steps (simulation) or completed query blocks (robot)."""
    transitions: int = 0
    """Replay entries added."""
    episodes: int = 0
    update_debt: float = 0.0
    """Gradient steps owed (fractional part carried over)."""
    update_seconds: float = 0.0
    """Wall time spent in SAC updates."""


class Learner:
    """SAC + replay + latent map + counters + run-folder writers; see the module docstring.

    ``latent`` maps the SAC action to the generator's noise and owns the bound (PSS: a basis and
    a complement stream; full latent: the identity).
    """

    def __init__(
        self,
        run_dir: str | Path,
        obs_spec: ObservationSpec,
        latent: LatentMap,
        sac: SACConfig,
        *,
        gradient_steps_per_step: float,
        warmup_steps: int,
        replay_capacity: int,
        device: str | torch.device = "cpu",
        seed: int = 0,
        tensorboard: bool = True,
        on_write: WriteHook | None = None,
        reprobe: Reprobe | None = None,
    ) -> None:
        if gradient_steps_per_step < 0:
            raise PSSError(
                f"the update rate must be >= 0 gradient steps per step, got {gradient_steps_per_step}"
            )
        if warmup_steps < 0:
            raise PSSError(f"the warm-up must be >= 0 steps, got {warmup_steps}")
        self.run_dir = Path(run_dir)
        (self.run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
        self.seed = int(seed)
        self.latent = latent
        self.obs_spec = obs_spec
        self.sac = SAC(obs_spec, latent.action_dim, latent.bound, sac, device, seed)
        self.policy = SteeringPolicy(self.sac.actor, latent, self.sac.rng)
        """Training's steering policy: the live actor, SAC's sampling stream, the run's map."""
        if reprobe is not None and latent.basis is None:
            raise PSSError("field 'adapt': a re-probed basis needs PSS (mode pss), not full latent")
        self.reprobe = reprobe
        """With ``adapt = "reprobe"``: when the basis is measured again (pss.learning.reprobe)."""
        self.replay = ReplayBuffer(
            replay_capacity,
            obs_spec,
            latent.action_dim,
            device,
            # a re-probe re-expresses the stored actions from the latents they decoded to
            noise_dim=latent.gen.noise_dim if reprobe is not None else None,
        )
        self.gradient_steps_per_step = float(gradient_steps_per_step)
        self.warmup_steps = int(warmup_steps)
        self.warmup_rng = np.random.default_rng(derive_seed(seed, "warmup"))
        self.counters = LearnerCounters()
        self.log = JsonlLog(self.run_dir / "metrics.jsonl")
        self.logs: dict[str, TrackedLog] = {"metrics.jsonl": self.log}
        self.on_write = on_write
        self._tensorboard = tensorboard
        self._tb: Any = None
        self._sums: dict[str, float] = {}
        self._n_updates_logged = 0
        self._seq = 0
        self._replay_file: str | None = None
        self._replay_saved_at = -1
        self._views: list[tuple[Any, Any]] = []
        """``(observation, sac_view of it)``, newest first (:meth:`sac_view`)."""

    # ------------------------------------------------------------------------------ properties
    @property
    def act_dim(self) -> int:
        return self.latent.action_dim

    @property
    def bound(self) -> float:
        return self.latent.bound

    @property
    def device(self) -> torch.device:
        return self.sac.device

    @property
    def warming_up(self) -> bool:
        """True while actions come from the prior (the first ``warmup_steps`` observed steps)."""
        return self.counters.steps < self.warmup_steps

    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / "checkpoints" / "latest.pt"

    def track(self, name: str, log: TrackedLog) -> None:
        """Have checkpoints record ``log``'s length and resumes restore it (before :meth:`resume`)."""
        self.logs[name] = log

    # ------------------------------------------------------------------------------ act
    def sac_view(self, obs: Any) -> Any:
        """``obs`` as SAC reads it: the base's features of the frames it sees through the
        base's encoder (pss.learning.base_features); unchanged otherwise. The last few views
        are kept by identity, so the observation a step acts on is not encoded again when
        that step is stored (the loops pass the same object to :meth:`act` and :meth:`observe`)."""
        for seen, view in self._views:
            if seen is obs:
                return view
        view = add_base_features(self.obs_spec, self.latent.gen, obs)
        if view is not obs:  # only observations that were encoded are worth keeping
            self._views = [(obs, view), *self._views[:2]]
        return view

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Latent actions ``[B, k or D]`` in ``[-bound, bound]`` for normalized ``obs [B, o]``.

        During the warm-up: prior noise ``N(0, I)`` clipped to the bound (DSRL); afterwards a
        sample of the SAC actor.
        """
        if self.warming_up:
            n = batch_size(obs)
            return self.latent.clip(self.warmup_rng.standard_normal((n, self.act_dim)))
        return self.policy.latent_action(self.sac_view(obs)).cpu().numpy()

    def noise(self, action: np.ndarray | torch.Tensor, obs: Any = None) -> torch.Tensor:
        """``w [B, D]`` for latent ``action [B, k or D]`` (PSS draws a fresh complement) at
        ``obs [B, ...]``, which a state-adaptive basis reads."""
        return self.latent(action, obs)

    # ------------------------------------------------------------------------------ store
    def observe(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        next_obs: np.ndarray,
        terminal: np.ndarray,
        env_steps: int,
        episodes_ended: int = 0,
        noise: np.ndarray | None = None,
    ) -> None:
        """Store one step's transitions ``(s [n, o], z [n, a], r [n], s' [n, o], d [n])``
        and, for a re-probed basis, the latents ``w [n, D]`` they decoded to.

        ``terminal`` is true only for real termination (or, with DSRL's time-limit rule, for the
        time limit too), never for a cut episode. ``env_steps`` counts the low-level actions this
        step executed. Past the warm-up, the step adds ``gradient_steps_per_step`` to the debt.
        """
        n = int(np.shape(action)[0])
        if n == 0:
            return
        # a frame SAC sees through the base's encoder is stored as those features
        obs, next_obs = (
            add_base_features(self.obs_spec, self.latent.gen, o) for o in (obs, next_obs)
        )
        self.replay.add(
            obs, action, reward, next_obs, np.asarray(terminal, np.float32),
            noise if self.replay.noise is not None else None,
        )  # fmt: skip
        c = self.counters
        c.transitions += n
        c.env_steps += int(env_steps)
        c.episodes += int(episodes_ended)
        c.steps += 1
        if c.steps > self.warmup_steps or self.warmup_steps == 0:
            c.update_debt += self.gradient_steps_per_step
        rp = self.reprobe
        if rp is not None and not self.warming_up and c.env_steps >= max(rp.next_at, rp.every):
            self._reprobe(rp)

    def _reprobe(self, rp: Reprobe) -> None:
        """Measure the basis again over the newest replay states, steer along it, and
        re-express the stored actions in it (pss.learning.reprobe)."""
        assert self.latent.basis is not None
        obs = self.replay.newest_obs(rp.states)
        basis, facts = reprobed_basis(self.latent.gen, obs, self.latent.basis, rp)
        self.latent.set_basis(basis)
        self.replay.reexpress(torch.as_tensor(basis.Vk, dtype=torch.float32), self.bound)
        rp.count += 1
        rp.next_at = self.counters.env_steps + rp.every
        self.write("reprobe", facts)

    def adapt_state(self) -> dict[str, Any] | None:
        """What a checkpoint keeps of a re-probed basis (the current ``V`` and the re-probe
        schedule); ``None`` for a basis that never changes."""
        if self.reprobe is None or self.latent.basis is None:
            return None
        V = torch.as_tensor(self.latent.basis.V, dtype=torch.float64)
        return {"V": V, **self.reprobe.state()}

    # ------------------------------------------------------------------------------ update
    @property
    def owed(self) -> int:
        """Whole gradient steps owed now."""
        return int(self.counters.update_debt) if len(self.replay) else 0

    def update(
        self,
        max_steps: int | None = None,
        max_seconds: float | None = None,
        chunk: int = 8,
        stop: threading.Event | None = None,
    ) -> int:
        """Pay the update debt: up to ``max_steps`` gradient steps and, when ``max_seconds`` is
        given, stopping at the first chunk boundary past it (or once ``stop`` is set). Returns
        the steps made.

        Without limits the whole debt is paid in one ``SAC.update`` call (one replay gather,
        one host read of the metrics).
        """
        n = self.owed
        if max_steps is not None:
            n = min(n, max(0, int(max_steps)))
        if n <= 0:
            return 0
        t0 = time.perf_counter()
        done = 0
        bounded = max_seconds is not None or stop is not None
        while done < n:
            if stop is not None and stop.is_set():
                break
            m = min(chunk, n - done) if bounded else n - done
            metrics = self.sac.update(self.replay.sample(m, self.sac.cfg.batch_size, self.sac.rng))
            for k, v in metrics.items():
                self._sums[k] = self._sums.get(k, 0.0) + v * m
            self._n_updates_logged += m
            done += m
            if max_seconds is not None and time.perf_counter() - t0 >= max_seconds:
                break
        self.counters.update_debt -= done
        self.counters.update_seconds += time.perf_counter() - t0
        return done

    def train_metrics(self) -> dict[str, float]:
        """Means of the SAC metrics over the gradient steps since the last call (``train/*``)."""
        if not self._n_updates_logged:
            return {}
        out = {f"train/{k}": v / self._n_updates_logged for k, v in self._sums.items()}
        self._sums, self._n_updates_logged = {}, 0
        out["train/updates"] = float(self.sac.updates)
        return out

    # ------------------------------------------------------------------------------ acting copy
    def actor_snapshot(self) -> nn.Module:
        """A frozen copy of the actor for acting while the learner trains (weights are swapped
        by replacing the whole copy, so an acting loop never sees half-updated weights)."""
        actor = copy.deepcopy(self.sac.actor).eval()
        actor.requires_grad_(False)
        return actor

    # ------------------------------------------------------------------------------ logging
    def write(self, event: str, values: dict[str, Any]) -> None:
        """One ``metrics.jsonl`` line (and TensorBoard scalars) at the current env-step count."""
        step = self.counters.env_steps
        self.log.write(event=event, env_steps=step, **values)
        if not self._tensorboard:
            return
        if self._tb is None:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(self.run_dir / "tb"), purge_step=step or None)
        for k, v in values.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
                self._tb.add_scalar(k, v, step)

    # ------------------------------------------------------------------------------ checkpoint
    def _written(self, what: str) -> None:
        if self.on_write is not None:
            self.on_write(what)

    def checkpoint(self, extra: dict[str, Any] | None = None) -> None:
        """Publish the learner's state as one unit: the replay file first (when it changed),
        then the manifest ``latest.pt`` by one rename, then the older replay files go."""
        ck = self.run_dir / "checkpoints"
        self._seq += 1
        if self._replay_file is None or self._replay_saved_at != self.counters.transitions:
            name = f"replay-{self._seq:06d}.npz"
            self.replay.save(ck / name)
            self._replay_file, self._replay_saved_at = name, self.counters.transitions
            self._written("replay")
        atomic_torch_save(
            {
                "format": RUN_FORMAT,
                "format_version": RUN_FORMAT_VERSION,
                "seq": self._seq,
                "sac": self.sac.state_dict(),
                "counters": dataclasses.asdict(self.counters),
                "warmup_rng": self.warmup_rng.bit_generator.state,
                "latent_rng": self.latent.rng.get_state(),
                "replay_file": self._replay_file,
                "logs": {name: log.lines for name, log in self.logs.items()},
                # the metrics gathered since the last train/* line, so the next line after a
                # resume averages the same updates as it would have without the kill
                "metric_sums": dict(self._sums),
                "metric_updates": self._n_updates_logged,
                "extra": extra or {},
                "adapt": self.adapt_state(),
            },
            self.checkpoint_path,
        )
        self._written("manifest")
        self._remove_stray_replays(keep=self._replay_file)
        self._written("cleanup")

    def _remove_stray_replays(self, keep: str | None) -> None:
        ck = self.run_dir / "checkpoints"
        for p in list(ck.glob("replay-*.npz")) + list(ck.glob("replay*.tmp.npz")):
            if p.name != keep:
                p.unlink(missing_ok=True)

    def resume(self) -> dict[str, Any] | None:
        """Continue from ``latest.pt`` if there is one; returns the loop's ``extra`` (None for a
        fresh run). Either way every tracked log is cut to what the checkpoint covers (nothing,
        for a fresh run), so the work a killed run did after it is redone, not repeated."""
        path = self.checkpoint_path
        if not path.exists():
            for log in self.logs.values():
                log.truncate_lines(0)
            self._remove_stray_replays(keep=None)
            return None
        st = load_run_checkpoint(path, self.device)
        self.sac.load_state_dict(st["sac"])
        self.counters = LearnerCounters(**st["counters"])
        self.warmup_rng.bit_generator.state = st["warmup_rng"]
        self.latent.rng.set_state(st["latent_rng"])
        replay_file = st.get("replay_file", "replay.npz")
        self.replay.load(self.run_dir / "checkpoints" / replay_file)
        self._seq = int(st.get("seq", 0))
        self._sums = {k: float(v) for k, v in (st.get("metric_sums") or {}).items()}
        self._n_updates_logged = int(st.get("metric_updates", 0))
        self._replay_file, self._replay_saved_at = replay_file, self.counters.transitions
        logs = st.get("logs")
        if logs is None:  # a version-2 checkpoint: cut metrics by env steps, as it did
            self.log.truncate("env_steps", self.counters.env_steps)
        else:
            for name, log in self.logs.items():
                log.truncate_lines(int(logs.get(name, 0)))
        if replay_file.startswith("replay-"):
            self._remove_stray_replays(keep=replay_file)
        adapt = st.get("adapt")
        if self.reprobe is not None and adapt:
            self.reprobe.load_state(adapt)
            self.latent.set_basis(restored_basis(self.latent.basis, adapt["V"]))
        return dict(st.get("extra") or {})

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()
            self._tb = None


def restored_basis(initial: SteeringBasis | None, V: Any) -> SteeringBasis:
    """The basis a checkpoint's ``adapt["V"]`` holds, with ``initial``'s k and provenance."""
    if initial is None:
        raise PSSError("a checkpoint with a re-probed basis belongs to a PSS run")
    return SteeringBasis(
        np.asarray(torch.as_tensor(V).numpy(), np.float64),
        initial.k,
        "top",
        None,
        initial.checkpoint_hash,
        initial.seed,
    )


def load_run_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> dict[str, Any]:
    """A run's ``latest.pt`` (weights only; one-line errors for foreign or damaged files)."""
    st = safe_torch_load(path, "run checkpoint", device)
    if st.get("format") != RUN_FORMAT or st.get("format_version") not in READABLE_VERSIONS:
        raise PSSError(
            f"run checkpoint '{path}' has format {st.get('format')!r} version "
            f"{st.get('format_version')!r}; this PSS reads {RUN_FORMAT!r} versions "
            f"{list(READABLE_VERSIONS)} (start the run in a new --run-dir)"
        )
    for key in ("sac", "counters", "warmup_rng", "latent_rng"):
        if key not in st:
            raise PSSError(f"run checkpoint '{path}' lacks '{key}'; it is damaged or foreign")
    return st
