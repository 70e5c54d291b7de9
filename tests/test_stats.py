"""Mean and 95% t-interval against hand-computed values and printed t tables."""
import math

import numpy as np
import pytest

from mfrl.learner.study.stats import band, betainc, mean_ci, ratio, t_cdf, t_quantile


@pytest.mark.parametrize("df, expected", [
    (1, 12.706204736), (2, 4.302652730), (3, 3.182446305), (7, 2.364624252), (10, 2.228138852),
    (24, 2.063898562), (100, 1.983971519),
])
def test_t_quantile_matches_t_tables(df, expected):
    assert t_quantile(0.975, df) == pytest.approx(expected, abs=1e-8)


def test_t_cdf_and_quantile_are_consistent_and_symmetric():
    assert t_cdf(0.0, 5) == pytest.approx(0.5)
    assert t_quantile(0.95, 24) == pytest.approx(1.710882080, abs=1e-8)  # one-sided 95%, df 24
    assert t_quantile(0.025, 24) == pytest.approx(-t_quantile(0.975, 24))
    for df in (1, 4, 30):
        for p in (0.6, 0.9, 0.999):
            assert t_cdf(t_quantile(p, df), df) == pytest.approx(p, abs=1e-10)
    # df = 1 is the Cauchy distribution: F(t) = 1/2 + atan(t)/pi
    assert t_cdf(2.5, 1) == pytest.approx(0.5 + math.atan(2.5) / math.pi, abs=1e-12)
    assert betainc(2.0, 3.0, 0.4) == pytest.approx(0.5248, abs=1e-12)  # 1 - sum_{j<2} C(4,j) .4^j .6^(4-j)


def test_mean_ci_against_hand_computed_values():
    # x = 1, 2, 3, 4: mean 2.5, s^2 = 5/3, se = sqrt(5/12) = 0.6454972, t(0.975, 3) = 3.1824463
    e = mean_ci([1, 2, 3, 4])
    assert e.mean == 2.5 and e.n == 4
    assert e.half_width == pytest.approx(3.182446305 * math.sqrt(5 / 12), abs=1e-8)
    assert e.half_width == pytest.approx(2.0542603, abs=1e-6)
    # x = 2, 4, 4, 4, 5, 5, 7, 9: mean 5, s^2 = 32/7, se = sqrt(4/7) = 0.7559289, t(0.975, 7) = 2.3646243 -> half-width 1.7874879
    e = mean_ci([2, 4, 4, 4, 5, 5, 7, 9])
    assert (e.mean, e.n) == (5.0, 8)
    assert (e.low, e.high) == (pytest.approx(5 - 1.7874879, abs=1e-6), pytest.approx(5 + 1.7874879, abs=1e-6))
    # a 90% interval is narrower: t(0.95, 7) = 1.8945786
    assert mean_ci([2, 4, 4, 4, 5, 5, 7, 9], 0.90).half_width == pytest.approx(1.8945786 * math.sqrt(4 / 7), abs=1e-6)


def test_mean_ci_edge_cases():
    assert mean_ci([]).n == 0 and math.isnan(mean_ci([]).mean)
    one = mean_ci([3.0])
    assert one.mean == 3.0 and one.n == 1 and math.isnan(one.low)
    same = mean_ci([2.0, 2.0, 2.0])
    assert (same.low, same.high) == (2.0, 2.0)
    # NaN means "undefined for this trial" and is left out
    assert mean_ci([1, 2, 3, 4, np.nan]) == mean_ci([1, 2, 3, 4])


def test_band_is_mean_ci_per_column():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(7, 5))
    x[2, 1] = x[5, 1] = np.nan
    x[:, 4] = np.nan
    x[0, 4] = 1.5
    b = band(x)
    for j in range(4):
        e = mean_ci(x[:, j])
        assert (b.mean[j], b.low[j], b.high[j], b.n[j]) == (
            pytest.approx(e.mean), pytest.approx(e.low), pytest.approx(e.high), e.n)
    assert b.n[1] == 5 and b.n[4] == 1 and b.mean[4] == 1.5 and math.isnan(b.low[4])
    with pytest.raises(ValueError):
        band(np.zeros(3))


def test_ratio_is_undefined_where_the_denominator_is_zero():
    r = ratio(np.array([1.0, 0.0, 3.0]), np.array([2.0, 0.0, 0.0]))
    assert r[0] == 0.5 and math.isnan(r[1]) and math.isnan(r[2])
