"""The ``adapt`` field's refusals (one line naming the field) and the ``fetch-adaptive`` sweep's
cells (docs/adaptive.md)."""

import pytest

from pss.errors import PSSError
from pss.experiments.sweeps import sweep
from pss.learning.config import TrainConfig


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"adapt": "local", "mode": "full"}, "field 'adapt' is 'local': an adaptive basis steers"),
        ({"adapt": "cluster", "basis": "random"}, "--basis random keeps a fixed"),
        ({"adapt": "local", "probe_method": "sketch"}, "field 'probe_method'"),
        (
            {"adapt": "reprobe", "visual_base": True, "sac_image_encoder": "base"},
            "the replay holds features, not frames",
        ),
        ({"adapt": "reprobe", "adapt_every": 0}, "field 'adapt_every' must be an integer >= 1"),
    ],
)
def test_an_adapt_that_cannot_run_is_refused_in_one_line(fields, match):
    with pytest.raises(PSSError, match=match):
        TrainConfig(task="fetch-pick-place", **fields).validate()


def test_the_default_is_the_global_basis_and_every_variant_validates():
    assert TrainConfig().adapt == "global"
    for a in ("global", "reprobe", "cluster", "local"):
        TrainConfig(task="fetch-pick-place", adapt=a).validate()


def test_fetch_adaptive_crosses_the_four_bases_with_five_seeds_on_the_h8_flow_base():
    sw = sweep("fetch-adaptive")
    assert sw.kind == "adaptive"  # what keeps its global arm out of Table II
    cells = sw.configs()
    assert sorted({c.adapt for _, _, _, c in cells}) == ["cluster", "global", "local", "reprobe"]
    assert sorted({s for _, _, s, _ in cells}) == [0, 1, 2, 3, 4]
    for _, _, _, c in cells:
        assert (c.family, c.base_horizon, c.mode, c.k, c.basis) == ("flow", 8, "pss", 8, "top")
        assert (c.total_env_steps, c.eval_every, c.eval_episodes, c.eval_base) == (
            30_000, 3_000, 100, True,
        )  # fmt: skip
        assert (c.warmup_steps, c.adapt_every, c.adapt_states) == (150, 5_000, 256)
        c.validate()
