"""Scripted demonstrations: six operators of mixed proficiency, one expert per task.

Stands in for RoboMimic's multi-human (MH) data when the download is absent (docs/tasks.md).
"""

from pss.scripted.operators import OPERATORS, Operator

__all__ = ["OPERATORS", "Operator"]
