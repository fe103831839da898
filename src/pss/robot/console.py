"""A person at the terminal as the :class:`~pss.robot.interface.Operator` of a session."""

from __future__ import annotations

import select
import sys

from pss.errors import PSSError
from pss.robot.interface import Outcome


class ConsoleOperator:
    """A person at the terminal: s = success, f = failure, a = abort (then Enter), and Enter
    alone when the reset is done. A status line shows phase, episode, last latency and learner
    state; ``session`` (if given) is read for it."""

    KEYS = {"s": Outcome.SUCCESS, "f": Outcome.FAILURE, "a": Outcome.ABORT}

    def __init__(self, stream=None, out=None, session=None) -> None:
        self.stream, self.out, self.session = stream or sys.stdin, out or sys.stderr, session

    def status(self, msg: str) -> None:
        s = self.session
        extra = ""
        if s is not None:
            extra = (
                f" | phase {s.phase} | episode {s.episode} | last latency {s.last_latency:.2f} s"
                f" | learner: {s.learner.sac.updates} updates, {s.learner.owed} owed"
            )
        print(f"[pss] {msg}{extra}", file=self.out, flush=True)

    def _line(self, timeout: float | None) -> str | None:
        if timeout is not None and hasattr(self.stream, "fileno"):
            try:
                ready, _, _ = select.select([self.stream], [], [], timeout)
            except (ValueError, OSError):
                ready = [self.stream]
            if not ready:
                return None
        line = self.stream.readline()
        if line == "":
            raise PSSError("operator console closed (end of input)")
        return line.strip().lower()

    def label(self, robot, episode: int, waypoints: int) -> Outcome | None:
        self.status(f"episode {episode}: {waypoints} waypoints; s/f/a + Enter to end it, or wait")
        key = self._line(0.0)
        return self.KEYS.get(key[:1]) if key else None

    def reset(self, robot, episode: int) -> None:
        self.status(f"reset the scene for episode {episode}, then press Enter")
        self._line(None)
        if hasattr(robot, "reset_scene"):
            robot.reset_scene(seed=episode)
