"""Simulated tasks (RoboMimic on robosuite, Fetch on Gymnasium-Robotics) and vector envs."""

from pss.envs.base import ChunkEnv, TaskEnv, TaskSpec
from pss.envs.registry import TASKS, make_env, register_gymnasium, task_spec

register_gymnasium()

__all__ = [
    "TASKS",
    "ChunkEnv",
    "TaskEnv",
    "TaskSpec",
    "make_env",
    "register_gymnasium",
    "task_spec",
]
