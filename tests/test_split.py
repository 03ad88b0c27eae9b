"""Flights, never windows, into train / val / test."""

from __future__ import annotations

import pytest

from mlfst.data.split import SPLITS, split_flights, with_calibration

FRACTIONS = {"train": 0.70, "val": 0.15, "test": 0.15}
FLIGHTS = list(range(1, 101))


def test_no_flight_is_in_two_sets_and_the_union_is_all_flights():
    splits = split_flights(FLIGHTS, FRACTIONS, seed=0)
    assert set(splits) == set(SPLITS)
    sets = [set(splits[s]) for s in SPLITS]
    assert sum(len(s) for s in sets) == len(FLIGHTS)
    assert set.union(*sets) == set(FLIGHTS)


def test_same_seed_gives_the_same_split():
    assert split_flights(FLIGHTS, FRACTIONS, seed=7) == split_flights(FLIGHTS, FRACTIONS, seed=7)


def test_same_seed_gives_the_same_split_whatever_the_input_order():
    shuffled = FLIGHTS[::-1]
    assert split_flights(shuffled, FRACTIONS, seed=7) == split_flights(FLIGHTS, FRACTIONS, seed=7)


def test_another_seed_gives_another_split():
    assert split_flights(FLIGHTS, FRACTIONS, seed=1) != split_flights(FLIGHTS, FRACTIONS, seed=2)


def test_fractions_are_respected_on_100_flights():
    splits = split_flights(FLIGHTS, FRACTIONS, seed=0)
    assert {s: len(v) for s, v in splits.items()} == {"train": 70, "val": 15, "test": 15}


def test_fractions_need_not_add_up_to_one():
    splits = split_flights(FLIGHTS, {"train": 6, "val": 2, "test": 2}, seed=0)
    assert {s: len(v) for s, v in splits.items()} == {"train": 60, "val": 20, "test": 20}


def test_three_flights_give_one_to_each_set():
    splits = split_flights([10, 20, 30], FRACTIONS, seed=0)
    assert all(len(splits[s]) == 1 for s in SPLITS)


def test_repeated_ids_count_once():
    splits = split_flights([1, 1, 2, 2, 3, 3], FRACTIONS, seed=0)
    assert sorted(f for part in splits.values() for f in part) == [1, 2, 3]


@pytest.mark.parametrize("flights", [[], [1], [1, 2], [4, 4, 5]])
def test_fewer_than_three_flights_raises(flights):
    with pytest.raises(ValueError, match="at least 3 flights"):
        split_flights(flights, FRACTIONS, seed=0)


def test_calibration_part_of_the_validation_flights_leaves_train_and_test_as_they_were():
    splits = split_flights(FLIGHTS, FRACTIONS, seed=0)
    with_calib = with_calibration(splits, 0.5, seed=0)
    assert with_calib["train"] == splits["train"] and with_calib["test"] == splits["test"]
    assert sorted(with_calib["val"] + with_calib["calib"]) == splits["val"]
    assert not set(with_calib["val"]) & set(with_calib["calib"])
    assert abs(len(with_calib["calib"]) - len(splits["val"]) / 2) <= 0.5
    assert with_calibration(splits, 0.5, seed=0) == with_calib      # deterministic
    assert with_calibration(splits, 0.0, seed=0) == splits          # off: val calibrates too
    one = {**splits, "val": splits["val"][:1]}
    assert "calib" not in with_calibration(one, 0.5, seed=0)        # one flight: nothing to cut
    with pytest.raises(ValueError, match="share"):
        with_calibration(splits, 1.0, seed=0)
