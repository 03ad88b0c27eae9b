"""Conformal regions: calibration reaches nominal coverage; the scores behave as defined."""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.stats import chi2

from helpers import recovery_s
from mlfst.evaluation.scoring.coverage import conditional_subsets, per_flight
from mlfst.evaluation.scoring.regions_anticipation import poisson_rate_interval, region_scores
from mlfst.regions import (
    LEVELS,
    MIN_GROUP_WINDOWS,
    Groups,
    Regions,
    change_score,
    conformal_quantile,
    online_step,
    replay_online,
    unconditional,
)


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


# --------------------------------------------------------------------------------------------
# Conditional (Mondrian) calibration
# --------------------------------------------------------------------------------------------

def heteroscedastic(n: int, seed: int) -> tuple[np.ndarray, ...]:
    """Errors whose scale depends on the cell (speed band, expected change) in a way the spread
    does not know: the spread is 1 everywhere."""
    rng = np.random.default_rng(seed)
    speed = rng.uniform(0, 14, n)
    change = rng.random(n) * (rng.random(n) < 0.3)
    cells = Groups().of(speed, change)
    scale = np.array([0.3, 0.8, 0.7, 1.5, 1.0, 3.0])[cells]
    errors = np.linalg.norm(rng.normal(size=(n, 2, 3)), axis=-1) * scale[:, None]
    return errors, np.ones_like(errors), speed, change, cells


def test_groups_map_speed_band_and_expected_change_to_cells():
    g = Groups((3.0, 9.0), 0.3)
    cells = g.of(np.array([0.0, 2.9, 3.0, 8.0, 9.0, 20.0]), np.array([0, .5, .29, .3, 0, 1]))
    np.testing.assert_array_equal(cells, [0, 1, 2, 3, 4, 5])
    assert g.n == 6 and len(g.names()) == 6 and g.names()[5] == ">= 9 m/s, change expected"
    probs = np.array([[0.9, 0.1, 0.1, 0.1, 0.1]])
    ahead = np.array([[[0.9, 0.1, 0.1, 0.1, 0.1], [0.2, 0.1, 0.1, 0.1, 0.8]]])
    assert change_score(probs, ahead) == pytest.approx([0.7])
    assert change_score(probs, np.zeros((1, 0, 5))) == pytest.approx([0.0])


@pytest.mark.parametrize("level", [0.8, 0.9])
def test_conditional_calibration_reaches_nominal_coverage_in_every_cell(level):
    """On residuals whose scale differs by cell, the marginal radius misses in the wide cells
    and over-covers in the narrow ones; the per-cell quantile holds in each."""
    errors, spread, _, _, cells = heteroscedastic(60_000, 3)
    fresh, f_spread, f_speed, f_change, f_cells = heteroscedastic(60_000, 4)
    regions = Regions.calibrate(errors, spread, cells=cells, groups=Groups())
    conditional = regions.radius(f_spread, level, regions.cells(f_speed, f_change))
    marginal = regions.radius(f_spread, level)
    for g in range(Groups().n):
        m = f_cells == g
        np.testing.assert_allclose((fresh[m] <= conditional[m]).mean(axis=0), level, atol=0.02)
    worst = min((fresh[f_cells == g] <= marginal[f_cells == g]).mean() for g in range(6))
    assert worst < level - 0.2
    np.testing.assert_allclose((fresh <= conditional).mean(), level, atol=0.01)


def test_cells_round_trip_and_a_small_cell_takes_the_marginal():
    errors, spread, _, _, cells = heteroscedastic(3000, 5)
    cells[cells == 5] = 4
    cells[:MIN_GROUP_WINDOWS - 1] = 5    # too few to calibrate on their own
    regions = Regions.calibrate(errors, spread, cells=cells, groups=Groups())
    assert regions.counts[5] == MIN_GROUP_WINDOWS - 1
    np.testing.assert_allclose(regions.cell_factors(0.9)[5], regions.factor(0.9))
    again = Regions.from_dict(regions.to_dict())
    assert again.groups == regions.groups and again.counts == regions.counts
    np.testing.assert_allclose(again.by_cell, regions.by_cell, atol=1e-6)
    plain = Regions.from_dict({"levels": list(LEVELS), "factors": regions.to_dict()["factors"]})
    assert plain.by_cell is None and plain.cell_factors(0.9).shape == (1, 2)


def test_conditional_subsets_and_per_flight_spread():
    labels = np.zeros((40, 5), np.uint8)
    labels[25:, 2] = 1                      # TURN from step 25 on
    ends = np.arange(0, 30)
    airborne = np.r_[np.zeros(5, bool), np.ones(25, bool)]
    speed = np.r_[np.zeros(10), np.full(10, 5.0), np.full(10, 12.0)]
    subsets = conditional_subsets(labels, ends, airborne, speed, transition_steps=5)
    assert subsets["airborne_0-3mps"].sum() == 5 and subsets["airborne_9mps_up"].sum() == 10
    np.testing.assert_array_equal(np.flatnonzero(subsets["transition"]), np.arange(20, 25))
    assert (subsets["transition"] ^ subsets["steady"]).all()
    errors = np.r_[np.zeros(150), np.ones(150)][:, None] * np.array([[1.0]])
    radius = np.full((300, 1), 0.5)
    flights = np.repeat([1, 2, 3], 100)
    out = per_flight(errors, radius, flights, {"1s": 0})["1s"]
    assert out["min"] == 0.0 and out["max"] == 1.0 and out["worst_flight"] == 3
    assert out["below_0.85"] == 2 and out["flights"] == 3


# --------------------------------------------------------------------------------------------
# Online regions
# --------------------------------------------------------------------------------------------

GAMMA = 0.05        # the default step
RECOVERY_S = 6.0    # errors doubled, at 10 Hz, the 3-s horizon (feedback 30 steps late)


def scaled_up_stream(n: int, seed: int, at: int, factor: float = 2.0) -> np.ndarray:
    e = np.linalg.norm(np.random.default_rng(seed).normal(size=(n, 3)), axis=1)
    e[at:] *= factor
    return e


@pytest.mark.parametrize("seed", range(5))
def test_online_coverage_returns_to_the_level_after_the_errors_double(seed):
    n, at, delay, level = 6000, 3000, 30, 0.9
    errors = scaled_up_stream(n, seed, at)
    base = np.full(n, np.sqrt(chi2.ppf(level, 3)))   # calibrated for the first half
    fixed = errors <= base
    online = replay_online(base, errors, np.zeros(n), np.arange(n), delay, 1 - level, GAMMA)
    covered = errors <= online
    assert fixed[at:].mean() < 0.5                    # the calibrated radius no longer holds
    assert recovery_s(covered, at) <= RECOVERY_S
    assert (covered[at + int(RECOVERY_S * 10):].mean()) == pytest.approx(level, abs=0.03)
    assert covered[:at].mean() == pytest.approx(level, abs=0.03)
    # the guarantee: miss rate - alpha <= (B + gamma (d + 1)) / (gamma T), with B the largest
    # log(error / base)
    b = max(np.log(errors / base).max(), 0.0)
    assert (~covered).mean() - (1 - level) <= (b + GAMMA * (delay + 1)) / (GAMMA * n)


@pytest.mark.parametrize("seed", range(3))
def test_online_radius_never_goes_below_the_calibrated_one(seed):
    # errors halve mid-way: two-sided, the rule would shrink the radius until 10 % miss again;
    # floored, it comes back to the calibrated radius and stays there
    n, at, delay, level = 4000, 2000, 30, 0.9
    errors = scaled_up_stream(n, seed, at, factor=0.5)
    base = np.full(n, np.sqrt(chi2.ppf(level, 3)))
    online = replay_online(base, errors, np.zeros(n), np.arange(n), delay, 1 - level, GAMMA)
    assert (online >= base - 1e-12).all()
    np.testing.assert_allclose(online[at + 200:], base[at + 200:])
    assert (errors[at:] <= online[at:]).mean() > 0.99
    two_sided = replay_online(base, errors, np.zeros(n), np.arange(n), delay, 1 - level, GAMMA,
                              floor=-np.inf)
    assert two_sided[-1] < 0.7 * base[-1]
    assert (errors[-1000:] <= two_sided[-1000:]).mean() == pytest.approx(level, abs=0.03)


def test_online_pairs_each_error_with_its_own_stream_and_skips_unscored_ones():
    base = np.ones(6)
    errors = np.array([5.0, 5.0, np.nan, 5.0, 0.0, 0.0])
    streams = np.array([1, 2, 1, 2, 1, 1])
    ends = np.array([0, 0, 1, 1, 2, 3])
    r = replay_online(base, errors, streams, ends, 1, 0.1, 0.5)
    # stream 1: end 1 sees end 0's miss; end 2 sees end 1's NaN (no update); end 3 sees end 2
    np.testing.assert_allclose(np.log(r), [0, 0, 0.45, 0.45, 0.45, 0.45 - 0.05])
    assert online_step(np.zeros(2), np.array([True, False]), 0.1, 0.5) == pytest.approx(
        [0.45, 0.0])    # never below 0: a radius never tighter than calibrated
    assert online_step(np.array([0.2]), np.array([False]), 0.1, 0.5) == pytest.approx([0.15])
    np.testing.assert_allclose(replay_online(base, errors, streams, ends, 1, 0.1, 0.0), base)


def test_online_scale_is_kept_per_cell_and_moved_by_the_cell_the_radius_came_from():
    # one stream: windows alternate cells 0, 1, 0, 1, ...; every error misses, delay 1, so each
    # error moves the scale of the cell of the window it scores, never the other
    base, ends = np.ones(6), np.arange(6)
    cells = np.array([0, 1, 0, 1, 0, 1])
    r = replay_online(base, np.full(6, 9.0), np.zeros(6), ends, 1, 0.1, 0.5, cells)
    # end 1 (cell 1) sees end 0's miss (cell 0): cell 1 still at 0; end 2 (cell 0): cell 0 at
    # 0.45, and cell 1 moved by end 1; ...
    np.testing.assert_allclose(np.log(r), [0, 0, 0.45, 0.45, 0.9, 0.9])
    one = replay_online(base, np.full(6, 9.0), np.zeros(6), ends, 1, 0.1, 0.5)
    np.testing.assert_allclose(np.log(one), [0, 0.45, 0.9, 1.35, 1.8, 2.25])
