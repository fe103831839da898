"""What can go wrong with a policy, as the robot runtime sees it: the errors a policy raises and
the faults a drill injects. Production code (the timed policy, the remote client, the server)
raises these; the simulator only decides when (``pss.robot.sim_robot``)."""

from __future__ import annotations

from dataclasses import dataclass

from pss.errors import PSSError


class PolicyDied(PSSError):
    """The policy (server) stopped answering, or was never reached."""


class InferenceTimeout(PSSError):
    """No chunk came back within the inference timeout."""


@dataclass(frozen=True)
class PolicyFaults:
    """A drill: the policy stalls at query ``stall_at`` for ``stall_s`` or dies at ``die_at``."""

    stall_at: int | None = None
    stall_s: float = 5.0
    die_at: int | None = None
