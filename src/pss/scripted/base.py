"""The part every scripted expert shares: operator noise, pauses, phase bookkeeping."""

from __future__ import annotations

import numpy as np

from pss.scripted.operators import Hesitation, Operator, OUNoise


class Expert:
    """A scripted controller for one episode: ``act(env) -> raw action [action_dim]``.

    Subclasses implement :meth:`plan` (the clean command for the current phase, raw units) and
    set ``motion_dims`` (the command entries that noise and pauses affect; the gripper is not).
    """

    action_dim: int = 7
    motion_dims: slice = slice(0, 6)
    step_scale: float = 0.05
    """Metres moved by a full-scale position command in one step."""
    pace: float = 1.0
    """Task-level speed factor on every operator's maximum command (teleoperation is slower
    on some tasks than a script; this sets the demonstration lengths, docs/tasks.md)."""

    def __init__(self, op: Operator, rng: np.random.Generator) -> None:
        self.op = op
        self.rng = rng
        n = self.motion_dims.stop - self.motion_dims.start
        self.noise = OUNoise(n, op.noise, op.noise_corr, rng)
        self.pause = Hesitation(op, rng)
        self.phase = 0
        self.phase_steps = 0
        self.regrasp_left = 1 if rng.random() < op.regrasp_prob else 0
        self.noise_scale = 1.0
        """Set by :meth:`plan`: operators steady their hand (less noise) in fine phases."""

    # helpers ----------------------------------------------------------------------------------
    def goto(self, current: np.ndarray, target: np.ndarray, speed: float = 1.0) -> np.ndarray:
        """Proportional position command towards ``target`` (raw units), clipped to max speed."""
        cmd = self.op.gain * (np.asarray(target) - np.asarray(current)) / self.step_scale
        lim = self.op.max_speed * speed * self.pace
        norm = np.linalg.norm(cmd)
        return cmd * (lim / norm) if norm > lim else cmd

    def next_phase(self, phase: int | None = None) -> None:
        self.phase = self.phase + 1 if phase is None else phase
        self.phase_steps = 0

    def tol(self, base: float) -> float:
        return base * self.op.tolerance

    # interface --------------------------------------------------------------------------------
    def plan(self, env) -> np.ndarray:
        raise NotImplementedError

    def act(self, env) -> np.ndarray:
        a = np.asarray(self.plan(env), dtype=np.float64).copy()
        self.phase_steps += 1
        if self.pause():
            a[self.motion_dims] = 0.0
        else:
            a[self.motion_dims] += self.noise_scale * self.noise()
        return np.clip(a, -1.0, 1.0)
