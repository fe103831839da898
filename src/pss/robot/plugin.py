"""Plug-in robots: ``--robot module:Class --robot-config FILE.json`` on ``pss robot train`` and
``pss robot deploy`` (docs/robot.md, "Writing a robot adapter").

The runtime imports ``module``, builds ``Class(config, clock=clock, normalization=normalization)``
(``config``: the JSON file's object, or ``{}``; ``clock``: the session's clock; ``normalization``:
the base's statistics, for adapters that map normalized actions to their own units) and checks,
before anything is written, that the object implements the :class:`~pss.robot.interface.Robot`
protocol and that its ``spec`` agrees with the frozen base. Each failure is one line.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pss.errors import PSSError
from pss.robot.interface import RobotSpec
from pss.utils.imports import import_attribute

METHODS = ("observe", "execute", "hold", "is_stationary", "settle", "__enter__", "__exit__")


def load_class(spec: str) -> type:
    """The class named ``module:Class``."""
    if spec.count(":") != 1 or not all(spec.split(":")):
        raise PSSError(f"field 'robot' must be module:Class (e.g. my_lab.arm:Arm), got '{spec}'")
    module, name = spec.split(":")
    cls = import_attribute(module, name, "field 'robot'")
    if not isinstance(cls, type):
        raise PSSError(f"field 'robot': module '{module}' has no class '{name}'")
    return cls


def read_config(path: Path | None) -> dict[str, Any]:
    if path is None:
        return {}
    p = Path(path)
    try:
        cfg = json.loads(p.read_text())
    except FileNotFoundError:
        raise PSSError(f"field 'robot_config': '{p}' does not exist") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise PSSError(f"field 'robot_config': '{p}' is not valid JSON ({e})") from None
    if not isinstance(cfg, dict):
        raise PSSError(
            f"field 'robot_config': '{p}' must hold a JSON object, got {type(cfg).__name__}"
        )
    return cfg


def check_robot(robot: Any, name: str, gen: Any) -> None:
    """One line for the first way ``robot`` breaks the Robot protocol or disagrees with ``gen``."""
    missing = [m for m in METHODS if not callable(getattr(robot, m, None))]
    if missing:
        raise PSSError(
            f"robot '{name}' does not implement the Robot protocol: no {', '.join(missing)} "
            "(pss.robot.interface.Robot; docs/robot.md)"
        )
    spec = getattr(robot, "spec", None)
    if not isinstance(spec, RobotSpec):
        raise PSSError(
            f"robot '{name}' has no spec of type pss.robot.interface.RobotSpec (got {type(spec).__name__})"
        )
    if (spec.obs_dim, spec.action_dim) != (gen.obs_dim, gen.action_dim):
        raise PSSError(
            f"robot '{name}' has obs/action dims {spec.obs_dim}/{spec.action_dim}, but the base "
            f"needs {gen.obs_dim}/{gen.action_dim}"
        )
    if spec.observation is not None:  # named features: the base reads them in the robot's order
        from pss.generators.base import bind_observation_spec

        bind_observation_spec(gen, spec.observation, f"the base of robot '{name}'")
    if not (spec.waypoint_s > 0 and spec.settle_s >= 0 and spec.max_waypoints >= 1):
        raise PSSError(
            f"robot '{name}' spec needs waypoint_s > 0, settle_s >= 0 and max_waypoints >= 1, got "
            f"{spec.waypoint_s}, {spec.settle_s}, {spec.max_waypoints}"
        )


def load_robot(spec: str, config: Path | None, clock: Any, gen: Any) -> Any:
    """Build and check the adapter ``spec`` (``module:Class``) for the base ``gen``."""
    cls = load_class(spec)
    cfg = read_config(config)
    try:
        robot = cls(cfg, clock=clock, normalization=getattr(gen, "normalization", None))
    except PSSError:
        raise
    except Exception as e:  # noqa: BLE001 - the adapter's own failure, as one line
        raise PSSError(f"robot '{spec}' failed to start ({type(e).__name__}: {e})") from None
    check_robot(robot, spec, gen)
    return robot
