"""Closed-form checks of SPEC section 5's curve metrics on hand-made curves, and Wilson intervals
against the paper's published hardware numbers."""

import math

import numpy as np
import pytest

from pss.utils.stats import (
    TooFewEvaluations,
    final_window_mean,
    late_variability,
    post_threshold_regressions,
    stable_step,
    wilson_interval,
)

STEPS = [0, 48_000, 96_000, 144_000, 192_000, 240_000, 288_000, 336_000]


def test_wilson_matches_the_papers_hardware_table():
    assert wilson_interval(2, 10) == pytest.approx((0.057, 0.510), abs=5e-4)
    assert wilson_interval(6, 10) == pytest.approx((0.313, 0.832), abs=5e-4)
    lo, hi = wilson_interval(0, 20)
    assert lo == 0.0 and hi == pytest.approx(0.161, abs=1e-3)


def test_final_window_mean_is_the_mean_of_the_last_five():
    rates = [0.1, 0.2, 0.3, 0.5, 0.6, 0.7, 0.8, 0.9]
    assert final_window_mean(rates) == pytest.approx((0.5 + 0.6 + 0.7 + 0.8 + 0.9) / 5)
    assert final_window_mean(rates, window=3) == pytest.approx(0.8)


def test_final_window_mean_with_a_reporting_horizon():
    # Flow-Lift: the last five at or before the horizon, not the last five of the run
    rates = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 1.0, 1.0]
    assert final_window_mean(rates, 5, STEPS, horizon=240_000) == pytest.approx(0.3)
    assert final_window_mean(rates, 5, STEPS, horizon=250_000) == pytest.approx(0.3)  # between
    assert final_window_mean(rates, 5, STEPS, horizon=288_000) == pytest.approx(0.48)


def test_final_window_mean_says_when_there_are_too_few_evaluations():
    with pytest.raises(TooFewEvaluations, match="only 3 evaluation"):
        final_window_mean([0.5, 0.6, 0.7])
    with pytest.raises(TooFewEvaluations, match=r"only 3 evaluation\(s\) at or before 96,000"):
        final_window_mean([0.1] * 8, 5, STEPS, horizon=96_000)


def test_stable_80_is_the_third_checkpoint_of_the_first_run_of_three():
    rates = [0.5, 0.81, 0.9, 0.7, 0.8, 0.85, 0.95, 0.99]
    #          the first run of three >= 0.8 is at indices 4, 5, 6 (0.8 counts)
    assert stable_step(STEPS, rates) == STEPS[6]


def test_stable_80_never_reached_and_reached_at_the_very_end():
    assert stable_step(STEPS, [0.79] * 8) is None
    assert stable_step(STEPS, [0.9, 0.9, 0.1, 0.9, 0.9, 0.1, 0.9, 0.9]) is None  # runs of two
    end = [0.1, 0.2, 0.3, 0.4, 0.5, 0.8, 0.9, 1.0]
    assert stable_step(STEPS, end) == STEPS[-1]


def test_late_variability_is_the_population_std_of_the_final_20_percent():
    rates = [0.0] * 8 + [0.6, 1.0]  # 10 checkpoints: the final 2
    assert late_variability(rates) == pytest.approx(0.2)  # population std of {0.6, 1.0}
    # 8 checkpoints: ceil(1.6) = 2 of them
    assert late_variability([0.0] * 6 + [0.5, 0.9]) == pytest.approx(0.2)
    # 15 checkpoints: ceil(3.0) = 3 of them
    assert late_variability([0.0] * 12 + [0.2, 0.5, 0.8]) == pytest.approx(np.std([0.2, 0.5, 0.8]))
    assert math.isnan(late_variability([]))


def test_a_late_window_of_one_evaluation_has_no_spread_rather_than_a_spread_of_zero():
    nine = [0.2, 0.3, 0.5, 0.6, 0.5, 0.4, 0.3, 0.1, 0.9]
    assert late_variability(nine) == pytest.approx(0.4)  # ceil(1.8) = 2: {0.1, 0.9}
    assert math.isnan(late_variability(nine, rounding="floor"))  # floor(1.8) = 1 evaluation
    assert math.isnan(late_variability([0.7]))
    assert math.isnan(late_variability([0.1, 0.9, 0.5, 0.3, 0.7]))  # 20 % of 5 = 1


def test_post_threshold_regressions_count_drops_after_the_first_crossing():
    assert post_threshold_regressions([0.5, 0.79, 0.8, 0.7, 0.9, 0.6, 0.95]) == 2
    assert post_threshold_regressions([0.1, 0.2, 0.3]) == 0  # never crossed
    assert post_threshold_regressions([0.7, 0.7, 0.85]) == 0  # crossed at the very end
