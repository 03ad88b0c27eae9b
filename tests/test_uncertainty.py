"""The flight-level bootstrap against explicit resampling and a case with a known answer."""

import numpy as np
import pytest
from sklearn.metrics import f1_score

from mlfst.evaluation.scoring.uncertainty import FlightBootstrap, f1_difference, f1_intervals


def _resampled(boot: FlightBootstrap, b: int, *arrays: np.ndarray) -> list[np.ndarray]:
    """Replicate b built by hand: each flight's windows repeated as often as it was drawn."""
    reps = boot.weights[b].astype(int)
    idx = np.concatenate([np.flatnonzero(boot.codes == f)
                          for f in range(boot.n_flights) for _ in range(reps[f])])
    return [a[idx] for a in arrays]


@pytest.fixture
def windows() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    flights = np.repeat(np.arange(12) * 7, rng.integers(5, 40, size=12))
    return flights, rng.gamma(2.0, 1.0, size=len(flights)) + flights / 50


def test_constant_values_give_a_zero_width_interval() -> None:
    boot = FlightBootstrap(np.repeat([1, 2, 3], 10), n_boot=200, seed=0)
    iv = boot.mean(np.full(30, 2.5))
    assert (iv.estimate, iv.low, iv.high) == pytest.approx((2.5, 2.5, 2.5))
    assert boot.quantile(np.full(30, 4.0), 0.9).high == 4.0


def test_mean_and_quantile_replicates_equal_explicit_resampling(windows) -> None:
    flights, values = windows
    boot = FlightBootstrap(flights, n_boot=50, seed=1)
    means = boot.mean_replicates(values)
    for q in (0.5, 0.9, 0.95):
        quants = boot.quantile_replicates(values, q)
        for b in (0, 17, 49):
            (v,) = _resampled(boot, b, values)
            assert means[b] == pytest.approx(v.mean())
            assert quants[b] == np.quantile(v, q, method="inverted_cdf")


def test_standard_error_of_the_mean_of_equal_flights_is_sd_over_root_f() -> None:
    # F flights of equal size, constant within a flight: the bootstrap distribution of the mean
    # is that of the mean of F draws from the flight values, SE = population sd / sqrt(F).
    rng = np.random.default_rng(0)
    f = 30
    per_flight = rng.normal(5.0, 2.0, size=f)
    flights = np.repeat(np.arange(f), 20)
    boot = FlightBootstrap(flights, n_boot=4000, seed=2)
    reps = boot.mean_replicates(per_flight[flights])
    assert reps.std() == pytest.approx(per_flight.std() / np.sqrt(f), rel=0.06)
    iv = boot.mean(per_flight[flights])
    assert iv.low < per_flight.mean() < iv.high
    half = 1.96 * per_flight.std() / np.sqrt(f)
    assert iv.high - iv.low == pytest.approx(2 * half, rel=0.12)


def test_f1_intervals_match_sklearn_on_a_replicate(windows) -> None:
    flights, _ = windows
    rng = np.random.default_rng(4)
    true = rng.integers(0, 2, size=(len(flights), 3))
    pred = np.where(rng.random(true.shape) < 0.8, true, 1 - true)
    boot = FlightBootstrap(flights, n_boot=30, seed=5)
    ivs = f1_intervals(boot, true, pred, ["a", "b", "c"])
    assert ivs["macro"].estimate == pytest.approx(f1_score(true, pred, average="macro"))
    assert ivs["b"].estimate == pytest.approx(f1_score(true[:, 1], pred[:, 1]))
    assert ivs["macro"].low <= ivs["macro"].estimate <= ivs["macro"].high
    perfect = f1_intervals(boot, true, true, ["a", "b", "c"])["macro"]
    assert (perfect.low, perfect.high) == (1.0, 1.0)


def test_paired_f1_difference_is_zero_for_the_same_predictions_and_signed_otherwise() -> None:
    rng = np.random.default_rng(6)
    flights = np.repeat(np.arange(10), 50)
    true = rng.integers(0, 2, size=(500, 2))
    worse = np.where(rng.random(true.shape) < 0.7, true, 1 - true)
    boot = FlightBootstrap(flights, n_boot=300, seed=7)
    same = f1_difference(boot, true, worse, worse)
    assert (same.low, same.high) == (0.0, 0.0)
    better = f1_difference(boot, true, true, worse)
    assert better.low > 0
    assert f1_difference(boot, true, true, worse, class_index=1).estimate == pytest.approx(
        1 - f1_score(true[:, 1], worse[:, 1]))


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="n_boot"):
        FlightBootstrap(np.arange(3), n_boot=0)
    with pytest.raises(ValueError, match="no flight"):
        FlightBootstrap(np.array([]))


def test_quantile_replicates_far_from_the_pooled_quantile_are_exact() -> None:
    # one flight of huge values and many small ones: a replicate that draws that flight often
    # (or never) has its 90 % quantile far from the pooled one, outside the summed band
    rng = np.random.default_rng(3)
    flights = np.repeat(np.arange(6), [400, 30, 30, 30, 30, 30])
    values = np.where(flights == 0, 100.0 + rng.random(len(flights)), rng.random(len(flights)))
    boot = FlightBootstrap(flights, n_boot=200, seed=4)
    for q in (0.1, 0.5, 0.9):
        quants = boot.quantile_replicates(values, q, band=0.01)
        for b in range(200):
            (v,) = _resampled(boot, b, values)
            assert quants[b] == np.quantile(v, q, method="inverted_cdf")
