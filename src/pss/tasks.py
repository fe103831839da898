"""The tasks PSS knows, as a simulator-free table (the bottom layer: data, generators and envs
all read a task's dimensions here without importing a simulator)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pss.errors import PSSError
from pss.observation import ObservationSpec


@dataclass(frozen=True)
class TaskSpec:
    """Static description of a task (what the registry and the README tables list)."""

    name: str
    obs_dim: int
    action_dim: int
    horizon: int
    """Episode length limit in low-level steps (truncation, not termination)."""
    suite: str
    """'robomimic' or 'fetch'."""
    sim_name: str
    """robosuite environment or Gymnasium-Robotics id."""
    extra: str
    """Name of the pip extra that provides the simulator."""
    default_arch: str = "lift"
    description: str = ""
    demo_mean_length: float | None = None
    """Mean length of the RoboMimic MH demonstrations (docs/tasks.md), when there is one."""
    kwargs: dict[str, Any] = field(default_factory=dict)
    factory: str | None = None
    """``module:attr`` of the callable that builds this task's Gymnasium env (a task of your
    own: ``pss.envs.external``); None for the built-in suites."""
    base_task: str | None = None
    """The task whose bases this one steers (the same simulator and observation, another view
    of it: ``fetch-pick-place-goal`` reads the ``fetch-pick-place`` bases); None: its own."""
    observation: ObservationSpec | None = None
    """Named features of the observation, when there are several; None: one flat ``"state"``
    of ``obs_dim``. ``obs_dim`` is then the width of its vector features (what a
    state-conditioned base reads)."""

    proprioception: tuple[int, ...] = ()
    """Entries of the state vector a visual base reads beside its camera frame: the robot's own
    state and the goal, never the object's (docs/visual.md). Empty: the task names none."""

    def __post_init__(self) -> None:
        if any(not 0 <= i < self.obs_dim for i in self.proprioception):
            raise PSSError(
                f"task '{self.name}': proprioception {list(self.proprioception)} must index "
                f"its {self.obs_dim} state entries"
            )
        if self.observation is not None and self.observation.vector_dim != self.obs_dim:
            raise PSSError(
                f"task '{self.name}': obs_dim {self.obs_dim} is not the width of its vector "
                f"features ({self.observation.describe()}: {self.observation.vector_dim})"
            )

    @property
    def bases_of(self) -> str:
        """The task name its bases are trained and shipped for."""
        return self.base_task or self.name

    @property
    def observation_spec(self) -> ObservationSpec:
        """What a policy on this task sees (pss.observation)."""
        return ObservationSpec.named_or_state(self.observation, self.obs_dim)


_ROBOMIMIC_PROPRIO = tuple(range(9))
"""robot0_eef_pos (3), robot0_eef_quat (4), robot0_gripper_qpos (2): the first nine entries
(pss.envs.robomimic); the object block after them is left out."""
_FETCH_PROPRIO = (0, 1, 2, 9, 10, 20, 21, 22, 23, 24, 25, 26, 27)
"""Gymnasium-Robotics' Fetch observation (``fetch/fetch_env.py`` ``_get_obs``) then the goal:
grip_pos (0-2), gripper_state (9-10), grip_velp (20-22), gripper_vel (23-24), desired_goal
(25-27); the object's position, relative position, rotation and velocities are left out."""

TASKS: dict[str, TaskSpec] = {
    "robomimic-lift": TaskSpec(
        "robomimic-lift",
        19,
        7,
        300,
        "robomimic",
        "Lift",
        "robomimic",
        "lift",
        "Panda lifts a cube (RoboMimic Lift)",
        demo_mean_length=104,
        proprioception=_ROBOMIMIC_PROPRIO,
    ),
    "robomimic-can": TaskSpec(
        "robomimic-can",
        23,
        7,
        300,
        "robomimic",
        "PickPlaceCan",
        "robomimic",
        "can",
        "Panda places a can in its bin (RoboMimic Can)",
        demo_mean_length=209,
        proprioception=_ROBOMIMIC_PROPRIO,
    ),
    "robomimic-square": TaskSpec(
        "robomimic-square",
        23,
        7,
        400,
        "robomimic",
        "NutAssemblySquare",
        "robomimic",
        "square",
        "Panda fits a square nut on its peg (RoboMimic Square)",
        demo_mean_length=269,
        proprioception=_ROBOMIMIC_PROPRIO,
    ),
    "fetch-pick-place": TaskSpec(
        "fetch-pick-place",
        28,
        4,
        50,
        "fetch",
        "FetchPickAndPlace-v4",
        "fetch",
        "small",
        "Fetch picks a block and places it at a goal, on the table or in the air",
        proprioception=_FETCH_PROPRIO,
    ),
    "fetch-push": TaskSpec(
        "fetch-push",
        28,
        4,
        50,
        "fetch",
        "FetchPush-v4",
        "fetch",
        "small",
        "Fetch pushes a block to a goal on the table",
        proprioception=_FETCH_PROPRIO,
    ),
}
# fetch-pick-place's one vector in two named features: the same simulator, horizon and bases
TASKS["fetch-pick-place-goal"] = dataclasses.replace(
    TASKS["fetch-pick-place"],
    name="fetch-pick-place-goal",
    description="fetch-pick-place with two named features, the robot and block state (25) and "
    "the goal (3): the task of the observation-spec tests, steering the fetch-pick-place bases",
    base_task="fetch-pick-place",
    observation=ObservationSpec.vectors(state=25, goal=3),
)
BUILTIN = frozenset(TASKS)
ALIASES = {
    "lift": "robomimic-lift",
    "can": "robomimic-can",
    "square": "robomimic-square",
    "pick-place": "fetch-pick-place",
    "push": "fetch-push",
}


ENTRY_POINTS = "pss.tasks"
"""The entry-point group of task suites: each entry names a callable that registers its tasks
with :func:`register_task` (docs/design.md, "Your env, your base")."""

_resolvers: list[Callable[[str], TaskSpec | None]] = []
_suites_loaded = False


def register_task(spec: TaskSpec, *, replace: bool = False) -> TaskSpec:
    """Add a task to the table (what a task suite's entry point calls). A name already taken is
    refused unless ``replace``; a built-in task is never replaced."""
    if spec.name in TASKS and not replace:
        if TASKS[spec.name] == spec:
            return spec
        raise PSSError(f"task '{spec.name}' is already registered")
    if spec.name in BUILTIN:
        raise PSSError(f"task '{spec.name}' is built in and cannot be replaced")
    TASKS[spec.name] = spec
    return spec


def add_resolver(resolve: Callable[[str], TaskSpec | None]) -> None:
    """Have :func:`task_spec` ask ``resolve`` about names the table lacks (``pss.envs`` adds
    the one that reads Gymnasium ids and ``module:factory`` names from the env itself)."""
    if resolve not in _resolvers:
        _resolvers.append(resolve)


def _load_suites() -> None:
    """Run the registration callables of the installed task suites, once."""
    global _suites_loaded
    if _suites_loaded:
        return
    _suites_loaded = True
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINTS):
        try:
            ep.load()()
        except Exception as e:  # noqa: BLE001 - a suite's import may fail in any way
            raise PSSError(
                f"task suite '{ep.name}' ({ep.value}) failed to register: {type(e).__name__}: {e}"
            ) from None


def task_spec(name: str) -> TaskSpec:
    """The :class:`TaskSpec` of ``name``: a built-in task (short aliases ``lift``, ``can``,
    ``square`` accepted), a registered one, or, once ``pss.envs`` is imported, a Gymnasium id
    ``gym:ENV_ID`` or a ``module:factory`` that builds a Gymnasium env."""
    key = ALIASES.get(name, name)
    if key not in TASKS:
        _load_suites()
    if key not in TASKS:
        for resolve in _resolvers:
            spec = resolve(key)
            if spec is not None:
                register_task(spec)
                break
    if key not in TASKS:
        hint = (
            " (gym:ENV_ID and module:factory need `import pss.envs`)"
            if ":" in key and not _resolvers
            else ""
        )
        raise PSSError(
            f"unknown task '{name}'; known tasks: {', '.join(TASKS)}, or gym:ENV_ID, "
            f"module:factory{hint}"
        )
    return TASKS[key]
