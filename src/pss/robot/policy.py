"""The frozen policy as the robot runtime sees it: a decode that takes time on the session clock.

:class:`TimedPolicy` wraps any :class:`~pss.generators.base.Generator` (a local base or a
:class:`~pss.remote.generator.RemoteGenerator` talking to ``pss serve``). ``compute`` returns the
chunk and the latency it took (or, in a simulation, the latency the :class:`LatencyModel`
draws); ``query`` also lets that latency pass on the clock, which is what a synchronous training
query does while the robot stands still. Faults (a stall, a dying server) are injected here.
"""

from __future__ import annotations

import time
from typing import Any, Protocol

import numpy as np
import torch

from pss.generators.base import Generator
from pss.observation import with_batch_axis
from pss.remote.faults import InferenceTimeout, PolicyDied, PolicyFaults
from pss.robot.clock import Clock


class LatencySource(Protocol):
    """Draws a query's latency in seconds (the simulator's :class:`LatencyModel`)."""

    def sample(self, rng: np.random.Generator) -> float: ...


class TimedPolicy:
    """The frozen decoder on the session clock; ``latency`` (optional) replaces the measured
    compute time by a drawn one, which is how a simulation stands in for a slow VLA."""

    def __init__(
        self,
        gen: Generator,
        clock: Clock,
        latency: LatencySource | None = None,
        faults: PolicyFaults = PolicyFaults(),
        timeout_s: float = 2.0,
        seed: int = 0,
    ) -> None:
        self.gen, self.clock, self.latency, self.faults = gen, clock, latency, faults
        self.timeout_s = float(timeout_s)
        self.rng = np.random.default_rng(seed)
        self.queries = 0

    @property
    def horizon(self) -> int:
        return self.gen.horizon

    def state(self) -> dict[str, Any]:
        """What a session checkpoint keeps: the query count and the latency stream."""
        return {"queries": self.queries, "rng": self.rng.bit_generator.state}

    def load_state(self, st: dict[str, Any]) -> None:
        self.queries = int(st["queries"])
        self.rng.bit_generator.state = st["rng"]

    def compute(self, obs: np.ndarray, noise: torch.Tensor) -> tuple[np.ndarray, float]:
        """``(chunk [H, A], latency s)`` for one observation ``[obs_dim]`` and noise ``[D]``.

        Raises :class:`PolicyDied` when the (simulated) server is dead and
        :class:`InferenceTimeout` when the latency exceeds ``timeout_s``.
        """
        q = self.queries
        self.queries += 1
        if self.faults.die_at is not None and q >= self.faults.die_at:
            raise PolicyDied(f"the policy stopped answering at query {q} (server died)")
        t0 = time.perf_counter()
        chunk = (
            self.gen.decode(with_batch_axis(obs), noise.reshape(1, -1).to(self.gen.device))[0]
            .cpu()
            .numpy()
        )
        real = time.perf_counter() - t0
        lat = self.latency.sample(self.rng) if self.latency is not None else real
        if self.faults.stall_at is not None and q == self.faults.stall_at:
            lat += self.faults.stall_s
        if lat > self.timeout_s:
            raise InferenceTimeout(
                f"inference took {lat:.2f} s at query {q}, beyond the {self.timeout_s:.2f} s timeout"
            )
        return chunk, lat

    def query(self, obs: np.ndarray, noise: torch.Tensor) -> tuple[np.ndarray, float]:
        """``compute``, with its latency passing on the clock (the robot waits for it); a query
        past the timeout is given up on only once the timeout has passed."""
        t0 = time.perf_counter()
        try:
            chunk, lat = self.compute(obs, noise)
        except InferenceTimeout:
            if self.clock.virtual:
                self.clock.sleep(self.timeout_s)
            else:
                time.sleep(max(0.0, self.timeout_s - (time.perf_counter() - t0)))
            raise
        if self.clock.virtual:
            self.clock.sleep(lat)
        else:  # a simulated latency longer than the real compute: wait the rest
            time.sleep(max(0.0, lat - (time.perf_counter() - t0)))
        return chunk, lat
