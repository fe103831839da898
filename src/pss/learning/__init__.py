"""The learning layer both loops use: the run configuration and presets, the learner (SAC +
replay + latent map + counters + checkpoints), the one builder, the reward formula, and the run
folder's records. ``pss.experiments`` (the simulated loop) and ``pss.robot`` (the state machine)
sit on it and never import each other."""

from pss.learning.config import TrainConfig
from pss.learning.presets import PRESETS, preset

__all__ = ["PRESETS", "TrainConfig", "preset"]
