"""The runner's evaluation/checkpoint schedule: what a checkpoint keeps and restores."""

import dataclasses

from pss.experiments.runner import Schedule
from pss.learning.presets import preset


def test_a_schedule_counts_evaluations_and_resets_and_round_trips_a_checkpoint():
    cfg = dataclasses.replace(preset("diffusion-fetch-pick-place-pss"), eval_every=100)
    s = Schedule.start(cfg)
    assert (s.next_eval, s.segment, s.resets) == (0, 0, 0) and s.due(0)
    s.evaluated(cfg.eval_every, wall=5.0)
    assert (s.next_eval, s.segment, s.resets, s.wall) == (100, 1, 1, 5.0)
    assert not s.due(99) and s.due(100)
    s.checkpointed(wall=7.0)  # the segment after the last evaluation: a reset, no evaluation
    assert (s.segment, s.resets, s.wall) == (1, 2, 7.0)
    s.ep_success = [1.0, 0.0]
    back = Schedule.restored(cfg, s.to_dict())
    assert back == s and back.ep_success is not s.ep_success
    assert back.finished(100, 100) is False  # the evaluation at 100 is still due
    assert Schedule.restored(cfg, {**s.to_dict(), "next_eval": 200}).finished(150, 100)
    # a checkpoint written before resets and ep_success existed reset once per evaluation
    old = Schedule.restored(cfg, {"segment": 3, "next_eval": 300, "best": 0.5, "wall": 1.0})
    assert (old.resets, old.ep_success, old.best) == (3, [], 0.5)
    # without an evaluation at the start, the first is due one interval in
    late = Schedule.start(dataclasses.replace(cfg, eval_at_start=False))
    assert late.next_eval == 100 and not late.due(0)
