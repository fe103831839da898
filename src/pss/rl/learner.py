"""The learner: the one object that owns what learning is (DESIGN.md, "One learner, two loops").

It holds the SAC agent, the replay, the latent map (and so the steering basis), typed counters,
named seed streams, the run folder's metric writers, and the checkpoint it resumes from. Two
loops drive it in CleanRL's order -- act, step, store, update, log -- and stay thin:

- the simulated runner (``pss.experiments.runner``) calls :meth:`Learner.act` once per vector
  step, :meth:`Learner.observe` after the step, and pays the update debt at once
  (:meth:`Learner.update`);
- the robot runtime (``pss.robot``) calls :meth:`Learner.act` once per synchronous training
  query, :meth:`Learner.observe` once per completed block, and pays the debt only while the
  operator resets the scene (``update(max_steps=..., max_seconds=...)``), so control never waits
  for learning.

Update debt: every observed step past the warm-up adds ``updates_per_step`` gradient steps
(DSRL's ``utd`` per vector step; SPEC section 4); :meth:`update` pays what is owed.

Run folder pieces written here::

    metrics.jsonl               one JSON line per log event (train/*, eval/*, time/*)
    tb/                         TensorBoard events of the same values
    checkpoints/latest.pt       SAC (networks, optimizers, temperature, RNG), counters, RNG
                                streams, and the loop's own state (``extra``)
    checkpoints/replay.npz      the replay buffer

Everything is loaded with ``torch.load(weights_only=True)``: a run folder received from someone
else cannot execute code.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from pss.errors import PSSError
from pss.generators.base import Generator
from pss.rl.replay import ReplayBuffer
from pss.rl.sac import SAC, SACConfig
from pss.steering.basis import SteeringBasis
from pss.steering.latent_env import LatentMap
from pss.utils.checkpoint import atomic_torch_save, safe_torch_load
from pss.utils.common import JsonlLog, derive_seed

RUN_FORMAT = "pss-run"
RUN_FORMAT_VERSION = 2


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

    ``gen`` provides the noise dimension and device of the latent map (its decode is the loop's
    business); ``basis`` is the PSS basis (``None``: full latent, the action is ``w`` itself).
    """

    def __init__(
        self,
        run_dir: str | Path,
        obs_dim: int,
        gen: Generator,
        basis: SteeringBasis | None,
        bound: float,
        sac: SACConfig,
        *,
        updates_per_step: float,
        warmup_steps: int,
        replay_capacity: int,
        device: str | torch.device = "cpu",
        seed: int = 0,
        tensorboard: bool = True,
    ) -> None:
        if updates_per_step < 0:
            raise PSSError(f"field 'updates_per_step' must be >= 0, got {updates_per_step}")
        self.run_dir = Path(run_dir)
        (self.run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
        self.seed = int(seed)
        self.bound = float(bound)
        self.latent = LatentMap(gen, basis, derive_seed(seed, "complement"))
        self.basis = basis
        self.sac = SAC(obs_dim, self.latent.action_dim, bound, sac, device, seed)
        self.replay = ReplayBuffer(replay_capacity, obs_dim, self.latent.action_dim, device)
        self.updates_per_step = float(updates_per_step)
        self.warmup_steps = int(warmup_steps)
        self.warmup_rng = np.random.default_rng(derive_seed(seed, "warmup"))
        self.counters = LearnerCounters()
        self.log = JsonlLog(self.run_dir / "metrics.jsonl")
        self._tensorboard = tensorboard
        self._tb: Any = None
        self._sums: dict[str, float] = {}
        self._n_updates_logged = 0

    # ------------------------------------------------------------------------------ properties
    @property
    def act_dim(self) -> int:
        return self.latent.action_dim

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

    # ------------------------------------------------------------------------------ act
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Latent actions ``[B, k or D]`` in ``[-bound, bound]`` for normalized ``obs [B, o]``.

        During the warm-up: prior noise ``N(0, I)`` clipped to the bound (DSRL); afterwards a
        sample of the SAC actor.
        """
        obs = np.asarray(obs, np.float32)
        if self.warming_up:
            a = self.warmup_rng.standard_normal((obs.shape[0], self.act_dim))
            return np.clip(a, -self.bound, self.bound).astype(np.float32)
        return self.sac.act(obs)

    def noise(self, action: np.ndarray | torch.Tensor) -> torch.Tensor:
        """``w [B, D]`` for latent ``action [B, k or D]`` (PSS draws a fresh complement)."""
        a = torch.as_tensor(action, dtype=torch.float32, device=self.latent.device)
        return self.latent(a.clamp(-self.bound, self.bound))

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
    ) -> None:
        """Store one step's transitions ``(s [n, o], z [n, a], r [n], s' [n, o], d [n])``.

        ``terminal`` is true only for real termination, never for a time limit or a cut
        episode. ``env_steps`` counts the low-level actions this step executed. Past the
        warm-up, the step adds ``updates_per_step`` to the update debt.
        """
        n = int(np.shape(obs)[0])
        if n == 0:
            return
        self.replay.add(obs, action, reward, next_obs, np.asarray(terminal, np.float32))
        c = self.counters
        c.transitions += n
        c.env_steps += int(env_steps)
        c.episodes += int(episodes_ended)
        c.steps += 1
        if c.steps > self.warmup_steps or self.warmup_steps == 0:
            c.update_debt += self.updates_per_step

    # ------------------------------------------------------------------------------ update
    @property
    def owed(self) -> int:
        """Whole gradient steps owed now."""
        return int(self.counters.update_debt) if len(self.replay) else 0

    def update(
        self, max_steps: int | None = None, max_seconds: float | None = None, chunk: int = 8
    ) -> int:
        """Pay the update debt: up to ``max_steps`` gradient steps and, when ``max_seconds`` is
        given, stopping at the first chunk boundary past it. Returns the steps made.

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
        while done < n:
            m = n - done if max_seconds is None else min(chunk, n - done)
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
    def checkpoint(self, extra: dict[str, Any] | None = None) -> None:
        """Write replay and ``latest.pt`` atomically (replay first: a kill between the two leaves
        the previous ``latest.pt``, whose counters still describe a prefix of the replay)."""
        self.replay.save(self.run_dir / "checkpoints" / "replay.npz")
        atomic_torch_save(
            {
                "format": RUN_FORMAT,
                "format_version": RUN_FORMAT_VERSION,
                "sac": self.sac.state_dict(),
                "counters": dataclasses.asdict(self.counters),
                "warmup_rng": self.warmup_rng.bit_generator.state,
                "latent_rng": self.latent.rng.get_state(),
                "extra": extra or {},
            },
            self.checkpoint_path,
        )

    def resume(self) -> dict[str, Any] | None:
        """Load ``latest.pt`` and the replay if present; returns the loop's ``extra`` (or None
        for a fresh run). Log lines written after that checkpoint are dropped (a resumed run
        redoes that work)."""
        path = self.checkpoint_path
        if not path.exists():
            return None
        st = load_run_checkpoint(path, self.device)
        self.sac.load_state_dict(st["sac"])
        self.counters = LearnerCounters(**st["counters"])
        self.warmup_rng.bit_generator.state = st["warmup_rng"]
        self.latent.rng.set_state(st["latent_rng"])
        self.replay.load(self.run_dir / "checkpoints" / "replay.npz")
        self.log.truncate("env_steps", self.counters.env_steps)
        return dict(st.get("extra") or {})

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()
            self._tb = None


def load_run_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> dict[str, Any]:
    """A run's ``latest.pt`` (weights only; one-line errors for foreign or damaged files)."""
    st = safe_torch_load(path, "run checkpoint", device)
    if st.get("format") != RUN_FORMAT or st.get("format_version") != RUN_FORMAT_VERSION:
        raise PSSError(
            f"run checkpoint '{path}' has format {st.get('format')!r} version "
            f"{st.get('format_version')!r}; this PSS reads {RUN_FORMAT!r} version "
            f"{RUN_FORMAT_VERSION} (start the run in a new --run-dir)"
        )
    return st


class ActorPolicy:
    """The SAC actor composed with a latent map and the generator: a chunk policy
    ``obs [B, o] -> chunk [B, H, A]`` for evaluation and deployment.

    It has its own seeded streams for the actor's sampling and the complement, so evaluating
    never disturbs the training streams.
    """

    def __init__(
        self,
        actor: nn.Module,
        gen: Generator,
        basis: SteeringBasis | None,
        bound: float,
        seed: int,
        deterministic: bool = False,
    ) -> None:
        self.actor, self.gen, self.bound, self.deterministic = (
            actor,
            gen,
            float(bound),
            deterministic,
        )
        self.latent = LatentMap(gen, basis, derive_seed(seed, "complement"))
        self.device = next(actor.parameters()).device
        self.g = torch.Generator(device=self.device).manual_seed(derive_seed(seed, "actor"))

    @torch.no_grad()
    def latent_action(self, obs: np.ndarray) -> torch.Tensor:
        o = torch.as_tensor(np.asarray(obs), dtype=torch.float32, device=self.device)
        a, _ = self.actor.sample(o, self.deterministic, self.g)
        return a

    @torch.no_grad()
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        a = self.latent_action(obs).to(self.latent.device)
        w = self.latent(a)
        o = torch.as_tensor(np.asarray(obs), dtype=torch.float32, device=self.gen.device)
        return self.gen.decode(o, w).cpu().numpy()
