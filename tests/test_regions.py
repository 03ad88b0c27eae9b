"""Conformal regions: calibration reaches nominal coverage; the scores behave as defined."""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.stats import chi2

from mlfst.evaluation.forecasts import poisson_rate_interval, region_scores
from mlfst.regions import LEVELS, Regions, conformal_quantile, unconditional


def test_conformal_quantile_is_the_finite_sample_rank():
    scores = np.arange(1.0, 11.0)            # 1 .. 10
    # ceil(11 * 0.9) = 10th smallest; ceil(11 * 0.5) = 6th
    assert conformal_quantile(scores, 0.9) == 10.0
    assert conformal_quantile(scores, 0.5) == 6.0
    assert conformal_quantile(scores, 0.95) == float("inf")   # 11 > 10 scores
    with pytest.raises(ValueError, match="strictly between"):
        conformal_quantile(scores, 1.0)


@pytest.mark.parametrize("level", [0.5, 0.8, 0.9, 0.95])
def test_calibrated_regions_reach_nominal_coverage_on_known_residuals(level):
    """Heteroscedastic 3-D Gaussian errors of known scale: calibrated on one sample, the radius
    q * spread covers a fresh sample at the level (and the quantile of the scores is the
    chi distribution's, since error / sigma is chi with 3 degrees of freedom)."""
    rng = np.random.default_rng(0)
    n, hs = 20_000, 4
    sigma = rng.uniform(0.1, 2.0, size=(2 * n, hs))
    errors = np.linalg.norm(rng.normal(size=(2 * n, hs, 3)), axis=-1) * sigma
    regions = Regions.calibrate(errors[:n], sigma[:n])
    radius = regions.radius(sigma[n:], level)
    coverage = (errors[n:] <= radius).mean(axis=0)
    np.testing.assert_allclose(coverage, level, atol=0.01)
    np.testing.assert_allclose(regions.factor(level), np.sqrt(chi2.ppf(level, 3)), rtol=0.03)


def test_a_spread_that_tracks_the_error_gives_smaller_regions_at_the_same_coverage():
    rng = np.random.default_rng(1)
    n = 20_000
    sigma = rng.uniform(0.1, 2.0, size=(2 * n, 1))
    errors = np.abs(rng.normal(size=(2 * n, 1))) * sigma
    scaled = Regions.calibrate(errors[:n], sigma[:n]).radius(sigma[n:], 0.9)
    plain = unconditional(errors[:n]).radius(np.ones_like(sigma[n:]), 0.9)
    assert (errors[n:] <= scaled).mean() == pytest.approx(0.9, abs=0.01)
    assert (errors[n:] <= plain).mean() == pytest.approx(0.9, abs=0.01)
    assert scaled.mean() < 0.9 * plain.mean()


def test_regions_round_trip_and_refuse_uncalibrated_levels():
    rng = np.random.default_rng(2)
    regions = Regions.calibrate(rng.random((50, 3)), np.ones((50, 3)))
    again = Regions.from_dict(regions.to_dict())
    assert again.levels == LEVELS
    np.testing.assert_allclose(again.factors, regions.factors, atol=1e-6)
    with pytest.raises(ValueError, match=re.escape("0.5, 0.51, ..., 0.99")):
        regions.factor(0.925)
    with pytest.raises(ValueError, match="positive"):
        Regions.calibrate(np.ones((3, 2)), np.zeros((3, 2)))


def test_region_scores_on_hand_made_errors():
    errors = np.array([[0.5, 2.0]])
    radius = np.array([[1.0, 1.0]])
    s = region_scores(errors, radius, 0.9)
    np.testing.assert_array_equal(s["covered"], [[1.0, 0.0]])
    # radius + (error - radius)+ / alpha
    np.testing.assert_allclose(s["interval_score"], [[1.0, 1.0 + 1.0 / 0.1]])
    sigma = 1.0 / np.sqrt(chi2.ppf(0.9, 3))
    nll = 3 * np.log(sigma) + 1.5 * np.log(2 * np.pi) + errors ** 2 / (2 * sigma ** 2)
    np.testing.assert_allclose(s["nll"], nll)


def test_poisson_rate_interval_is_garwoods():
    # 3 events in 1 hour: the textbook exact interval 0.619 to 8.767
    low, high = poisson_rate_interval(3, 1.0)
    assert low == pytest.approx(0.619, abs=1e-3) and high == pytest.approx(8.767, abs=1e-3)
    assert poisson_rate_interval(0, 2.0) == pytest.approx([0.0, 3.689 / 2], abs=1e-3)
