"""The report's statistics say what they are: labelled intervals that are not the seeds' range,
paired tests whose verdicts follow from the data (each outcome on inputs made to give it), the
late-std window's rounding, and the binomial noise of an evaluation."""

import numpy as np
import pytest

from pss.experiments.report.stats import (
    IQM_MIN,
    T_BELOW,
    iqm,
    mean_interval,
    paired_test,
    sign_test,
    verdict,
)
from pss.utils.stats import binomial_noise, late_variability, late_window

pytest.importorskip("rliable", reason="needs the report extra (rliable, scipy)")


def test_three_seeds_get_a_t_interval_wider_than_their_range_and_say_so():
    iv = mean_interval([0.91, 0.93, 0.95])
    assert iv.method == "t" and iv.n == 3
    # mean ± t(0.975, 2) s / sqrt(3): t = 4.3027, s = 0.02
    half = 4.302653 * 0.02 / np.sqrt(3)
    assert iv.lo == pytest.approx(0.93 - half, abs=1e-6) and iv.hi == pytest.approx(
        0.93 + half, abs=1e-6
    )
    assert iv.lo < iv.low and iv.hi > iv.high  # not [min, max]
    assert "(t 95% CI, n=3)" in iv.text() and iv.range_text() == "0.910–0.950"


def test_a_t_interval_past_the_success_rate_range_is_cut_to_it_and_says_so():
    # two seeds: mean 0.368, t(0.975, 1) = 12.706, s = 0.1245 -> [-0.750, 1.486] before the cut
    iv = mean_interval([0.456, 0.280])
    assert (iv.lo, iv.hi) == (0.0, 1.0) and iv.clipped
    assert iv.text() == "0.368 [0.000, 1.000] (t 95% CI, clipped to [0, 1], n=2)"
    # one side only: the other bound is the t bound, untouched
    near_one = mean_interval([0.99, 0.95, 0.97])
    half = 4.302653 * 0.02 / np.sqrt(3)
    assert near_one.hi == 1.0 and near_one.lo == pytest.approx(0.97 - half, abs=1e-6)
    assert "clipped to [0, 1]" in near_one.text()
    near_zero = mean_interval([0.01, 0.03, 0.05])  # only the low side runs past the range
    assert near_zero.lo == 0.0 and near_zero.hi == pytest.approx(0.03 + half, abs=1e-6)
    assert near_zero.clipped and near_zero.label == "t 95% CI, clipped to [0, 1], n=3"
    inside = mean_interval([0.91, 0.93, 0.95])
    assert not inside.clipped and "clipped" not in inside.text()
    at_one = mean_interval([1.0, 1.0])  # a bound on the edge is not past it
    assert (at_one.lo, at_one.hi) == (1.0, 1.0) and not at_one.clipped


def test_a_paired_interval_past_the_range_of_a_difference_is_cut_to_it_and_says_so():
    # differences +0.8 and -0.7: mean +0.05, s = 1.0607, half = 12.706 * s / sqrt(2) = 9.53
    t = paired_test({0: 0.9, 1: 0.1}, {0: 0.1, 1: 0.8}, ("a", "b"))
    assert (t.lo, t.hi) == (-1.0, 1.0) and t.clipped and t.verdict == "not distinguishable"
    assert "[-1.000, +1.000] (paired t 95% CI, clipped to [-1, 1], n=2;" in t.text()
    # differences -0.8, -0.9, -1.0: mean -0.9, half = 4.3027 * 0.1 / sqrt(3) = 0.248 (low side only)
    low = paired_test({0: 0.2, 1: 0.1, 2: 0.0}, {0: 1.0, 1: 1.0, 2: 1.0}, ("a", "b"))
    assert low.lo == -1.0 and low.hi == pytest.approx(-0.9 + 0.24842, abs=1e-4) and low.clipped
    assert low.verdict == "contradicted"
    inside = paired_test({0: 0.9, 1: 0.8, 2: 0.85}, {0: 0.7, 1: 0.65, 2: 0.7}, ("a", "b"))
    assert not inside.clipped and "clipped" not in inside.text() and inside.lo > 0


def test_from_ten_seeds_the_interval_is_rliables_stratified_bootstrap():
    from pss.experiments.report.stats import aggregate

    vals = list(np.linspace(0.80, 0.95, T_BELOW))
    iv = mean_interval(vals, reps=500, seed=0)
    assert iv.method == "stratified bootstrap" and iv.n == T_BELOW
    ref = aggregate({"x": vals}, 500, 0)["x"]  # rliable's own numbers
    assert (iv.lo, iv.hi) == (ref["mean_lo"], ref["mean_hi"])
    assert iv.low < iv.lo < iv.mean < iv.hi < iv.high  # narrower than the range
    assert "stratified bootstrap 95% CI, n=10" in iv.text()


def test_one_run_has_no_interval():
    iv = mean_interval([0.5])
    assert iv.lo is None and iv.text() == "0.500 (n=1)"


def test_the_iqm_is_only_given_from_its_minimum():
    vals = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.9, 1.0]
    assert IQM_MIN == 8 and iqm(vals[:7]) is None and iqm([0.1, 0.5, 0.9]) is None
    # the middle half of 8: 0.2, 0.3, 0.4, 0.5 -> 0.35 (the mean is 0.425)
    assert iqm(vals) == pytest.approx(0.35) and np.mean(vals) == pytest.approx(0.425)


SEEDS = range(6)


def test_a_consistent_gain_is_confirmed():
    b = {s: 0.6 + 0.02 * s for s in SEEDS}
    a = {s: b[s] + 0.05 + 0.005 * (-1) ** s for s in SEEDS}
    t = paired_test(a, b, ("PSS", "full"))
    assert t.verdict == "confirmed" and t.lo > 0 and t.p_paired < 0.05
    assert t.diff == pytest.approx(0.05, abs=1e-3)


def test_a_consistent_loss_is_contradicted():
    b = {s: 0.6 + 0.02 * s for s in SEEDS}
    a = {s: b[s] - 0.05 + 0.005 * (-1) ** s for s in SEEDS}
    assert paired_test(a, b, ("PSS", "full")).verdict == "contradicted"


def test_a_mixed_difference_is_not_distinguishable_even_when_the_mean_is_ahead():
    b = {s: 0.6 for s in SEEDS}
    a = {s: 0.6 + (0.08 if s % 2 else -0.06) for s in SEEDS}  # ahead by 0.01 on average
    t = paired_test(a, b, ("PSS", "full"))
    assert t.diff > 0 and t.verdict == "not distinguishable" and t.lo < 0 < t.hi


def test_the_pairing_uses_the_shared_seeds_only_and_needs_two():
    t = paired_test({0: 0.9, 5: 0.8}, {0: 0.5, 7: 0.1}, ("a", "b"))
    assert t.n == 1 and t.verdict == "too few seeds"
    assert verdict(0.1, 0.2, 1) == "too few seeds" and verdict(0.1, 0.2, 3) == "confirmed"
    assert (
        verdict(-0.2, -0.1, 3) == "contradicted" and verdict(-0.1, 0.1, 3) == "not distinguishable"
    )


def test_the_paired_test_sees_what_welch_cannot():
    # a large spread between seeds, a small but consistent gain: paired confirms, Welch does not
    b = {s: 0.3 + 0.1 * s for s in SEEDS}
    a = {s: b[s] + 0.02 + 0.001 * s for s in SEEDS}
    t = paired_test(a, b, ("a", "b"))
    assert t.verdict == "confirmed" and t.p_welch > 0.5


def test_sign_test():
    assert sign_test(5, 0) == pytest.approx(2 * 0.5**5)
    assert sign_test(2, 1) == pytest.approx(1.0)
    assert sign_test(0, 0) == 1.0


def test_late_windows_state_their_rounding():
    assert late_window(11) == 3 and late_window(11, rounding="floor") == 2
    assert late_window(10) == 2 == late_window(10, rounding="floor")
    assert late_window(3, rounding="floor") == 1  # never empty
    rates = [0.5] * 8 + [0.9, 0.8, 1.0]
    assert late_variability(rates) == pytest.approx(np.std([0.9, 0.8, 1.0]))
    assert late_variability(rates, rounding="floor") == pytest.approx(np.std([0.8, 1.0]))


def test_binomial_noise_of_an_evaluation():
    assert binomial_noise(0.93, 100) == pytest.approx(0.02551, abs=1e-5)
    assert binomial_noise(0.5, 50) == pytest.approx(0.07071, abs=1e-5)
    assert binomial_noise(1.2, 100) == 0.0 == binomial_noise(0.0, 100)  # clamped to [0, 1]
    assert np.isnan(binomial_noise(0.5, 0))


# ------------------------------------------------------------------------------ family tests
def test_holm_matches_its_step_down_definition():
    from pss.experiments.report.stats import holm

    # sorted 0.01, 0.02, 0.04 of m = 3: 0.03, max(0.03, 0.04), max(0.04, 0.04)
    assert holm([0.04, 0.01, 0.02]) == pytest.approx([0.04, 0.03, 0.04])
    assert holm([0.5, 0.6]) == pytest.approx([1.0, 1.0])  # capped at 1, kept monotone
    out = holm([float("nan"), 0.01])
    assert np.isnan(out[0]) and out[1] == pytest.approx(0.01)  # a family of one


def test_the_sign_flip_p_is_exact_with_its_floor_at_two_over_two_to_the_n():
    from pss.experiments.report.stats import sign_flip_p

    assert sign_flip_p([0.1, 0.2, 0.3]) == pytest.approx(0.25)  # all positive: 2 of 8 patterns
    assert sign_flip_p([0.1, 0.2, 0.3, 0.1, 0.2]) == pytest.approx(0.0625)
    # one negative of three: |mean| of +-0.1 +-0.2 +-0.3 >= |0.1 + 0.2 - 0.3| = 0 for every pattern
    assert sign_flip_p([0.1, 0.2, -0.3]) == pytest.approx(1.0)
    # [0.3, 0.2, -0.1]: patterns with |sum| >= 0.4: +++ (0.6), ++- (0.4) and their mirrors
    assert sign_flip_p([0.3, 0.2, -0.1]) == pytest.approx(4 / 8)


def test_paired_tests_carry_the_sign_flip_p_only_up_to_five_pairs():
    from pss.experiments.report.stats import paired_test

    a = {s: 0.5 + 0.1 * s for s in range(5)}
    b = {s: 0.4 + 0.1 * s + 0.01 * (s % 2) for s in range(5)}
    assert paired_test(a, b, ("a", "b")).p_sign_flip == pytest.approx(0.0625)
    a6 = {**a, 5: 1.0}
    b6 = {**b, 5: 0.9}
    assert paired_test(a6, b6, ("a", "b")).p_sign_flip is None


def test_adjusting_a_family_recomputes_its_verdicts_and_marks_the_sign_flip_disagreement():
    from pss.experiments.report.build import Claim, adjust

    def claim(p, effect, family, flip=None):
        return Claim("c", "", "", "", "", "confirmed", family, p, None, flip, effect, 3)

    # one family of three: 0.01 -> 0.03 (confirmed), 0.02 -> 0.04, 0.04 -> 0.04; another of one
    a, b, c = claim(0.01, 0.1, "s1", 0.25), claim(0.04, 0.1, "s1"), claim(0.02, -0.2, "s1")
    d = claim(0.04, 0.1, "s2")
    untested = Claim("stable", "", "", "", "", "not distinguishable", "s1")
    adjust([a, b, c, d, untested])
    assert (a.p_holm, b.p_holm, c.p_holm, d.p_holm) == pytest.approx((0.03, 0.04, 0.04, 0.04))
    assert a.verdict == "confirmed" and c.verdict == "contradicted" and d.verdict == "confirmed"
    assert a.sign_flip_disagrees  # 0.25 at n = 3 cannot reach 0.05
    assert untested.p_holm is None and untested.verdict == "not distinguishable"
    agree = claim(0.001, 0.1, "s4", flip=0.01)  # both significant: no mark
    adjust([agree])
    assert agree.verdict == "confirmed" and not agree.sign_flip_disagrees
    e = claim(0.03, 0.1, "s3")
    f = claim(0.04, 0.1, "s3")
    adjust([e, f])  # 0.03 x 2 = 0.06: no longer below 0.05 once the family is counted
    assert e.verdict == "not distinguishable" and f.verdict == "not distinguishable"


def test_newcombe_difference_matches_his_worked_example():
    from pss.utils.stats import newcombe_difference

    # Newcombe (1998), Table II example (a): 56/70 vs 48/80 -> 0.2000, [0.0524, 0.3339]
    d, lo, hi = newcombe_difference(56, 70, 48, 80)
    assert d == pytest.approx(0.2) and lo == pytest.approx(0.0524, abs=1e-4)
    assert hi == pytest.approx(0.3339, abs=1e-4)
    # a difference of 0 with equal counts is symmetric around 0
    d, lo, hi = newcombe_difference(10, 20, 10, 20)
    assert d == 0 and lo == pytest.approx(-hi)


def test_identical_differences_take_the_exact_sign_flip_p_not_zero():
    """Rates move in steps of 1/60: two seeds can differ by exactly the same amount. The t
    statistic is then undefined; the exact sign-flip p (2 / 2^n) stands in, so two seeds never
    confirm a claim on their own, while six identical shifts do (2 / 64 < 0.05)."""
    from pss.experiments.report.stats import paired_test

    two = paired_test({1: 0.9, 2: 0.8}, {1: 0.8, 2: 0.7}, ("a", "b"))
    assert two.p_paired == 0.5 and two.verdict == "confirmed"  # the interval is the point +0.1
    from pss.experiments.report.stats import verdict_from_p

    assert verdict_from_p(two.p_paired, two.diff, two.n) == "not distinguishable"
    six = paired_test({s: 0.9 for s in range(6)}, {s: 0.8 for s in range(6)}, ("a", "b"))
    assert six.p_paired == 2 / 64 and verdict_from_p(six.p_paired, six.diff, 6) == "confirmed"
