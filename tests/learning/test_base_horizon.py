"""``--base-horizon``: the built-in long-chunk base of a task (docs/presets.md), what the
``fetch-adaptive`` sweep steers, picked by its chunk length."""

import pytest
import torch

from pss.errors import PSSError
from pss.generators.zoo import builtin_checkpoint, robot_base
from pss.learning.build import load_base
from pss.learning.config import TrainConfig


def test_base_horizon_picks_the_shipped_long_chunk_base():
    cfg = TrainConfig(task="fetch-pick-place", family="flow", base_horizon=8)
    cfg.validate()
    gen, ck = load_base(cfg, torch.device("cpu"))
    assert gen.horizon == 8 and gen.noise_dim == 32
    assert ck == robot_base("fetch-pick-place", "flow")  # the robot default, the same file
    standard, _ = load_base(
        TrainConfig(task="fetch-pick-place", family="flow"), torch.device("cpu")
    )
    assert standard.horizon == 4


def test_a_horizon_without_a_shipped_base_or_beside_a_checkpoint_is_one_line():
    with pytest.raises(PSSError, match=r"field 'base_horizon'.*fetch-pick-place_flow_h8"):
        builtin_checkpoint("fetch-pick-place", "flow", horizon=5)
    cfg = TrainConfig(
        task="fetch-pick-place", base_horizon=8, checkpoint=builtin_checkpoint("fetch-pick-place")
    )
    with pytest.raises(PSSError, match="field 'base_horizon' picks a built-in base"):
        cfg.validate()
