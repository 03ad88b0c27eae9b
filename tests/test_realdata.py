"""Prepare and label three real CMU flights from data/raw (present after `dvc pull`)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mlfst import STATES
from mlfst.data.labels import LABEL_COLUMNS, label_steps
from mlfst.data.prepare import prepare_folder
from mlfst.data.validate import FlightRules, validate_paths

RAW = Path(__file__).resolve().parents[1] / "data" / "raw"
FLIGHTS = (10, 109, 200)  # 109 has a logging gap over 1 s in the air

pytestmark = [
    pytest.mark.realdata,
    pytest.mark.skipif(not (RAW / "parameters.csv").exists(),
                       reason="data/raw is absent: run `dvc pull` (CI does)"),
]


@pytest.fixture(scope="module")
def labelled(tmp_path_factory: pytest.TempPathFactory) -> pd.DataFrame:
    from mlfst.config import as_dict, compose_config

    cfg = as_dict(compose_config(conf_dir=RAW.parents[1] / "conf"))
    root = tmp_path_factory.mktemp("raw")
    (root / "flights").mkdir()
    params = pd.read_csv(RAW / "parameters.csv")
    params[params["flight"].isin(FLIGHTS)].to_csv(root / "parameters.csv", index=False)
    for f in FLIGHTS:
        shutil.copy(RAW / "flights" / f"{f}.csv", root / "flights" / f"{f}.csv")
    steps, dropped = prepare_folder(root, cfg["data"], routes=["R1"], progress=False)
    assert dropped == []
    return label_steps(steps, cfg["data"]["resample_hz"], cfg["labels"])


def test_every_flight_is_on_a_uniform_10hz_grid_inside_its_segments(labelled: pd.DataFrame
                                                                     ) -> None:
    assert sorted(labelled["flight"].unique()) == list(FLIGHTS)
    for _, seg in labelled.groupby(["flight", "segment"]):
        np.testing.assert_allclose(np.diff(seg["t"].to_numpy()), 0.1, atol=1e-9)
    # flight 109's gap splits it into segments, and no step is placed inside the gap
    assert labelled.loc[labelled["flight"] == 109, "segment"].nunique() >= 2


def test_rotated_velocity_matches_the_motion_of_the_positions(labelled: pd.DataFrame) -> None:
    for _, seg in labelled.groupby(["flight", "segment"]):
        if len(seg) < 100:
            continue
        fd = np.gradient(seg[["e", "n", "u"]].to_numpy(), 0.1, axis=0)
        for i, col in enumerate(("ve", "vn", "vu")):
            assert np.corrcoef(seg[col], fd[:, i])[0, 1] > 0.9, col


def test_flights_start_at_the_enu_origin_and_fly_a_route_of_hundreds_of_metres(
        labelled: pd.DataFrame) -> None:
    for _, fl in labelled.groupby("flight"):
        first = fl.iloc[0]
        assert abs(first["e"]) < 1 and abs(first["n"]) < 1 and abs(first["u"]) < 1
        assert np.hypot(fl["e"], fl["n"]).max() > 100


def test_labels_show_every_state_and_mostly_airborne_flight(labelled: pd.DataFrame) -> None:
    share = labelled[LABEL_COLUMNS].mean()
    assert (share > 0.01).all(), dict(zip(STATES, share, strict=True))
    assert 0.5 < labelled["airborne"].mean() < 0.95
    # ascending happens while climbing and descending while sinking
    air = labelled[labelled["airborne"]]
    assert air.loc[air["state_ASCEND"] == 1, "vu"].mean() > 0.5
    assert air.loc[air["state_DESCEND"] == 1, "vu"].mean() < -0.5


@pytest.mark.slow
def test_no_real_flight_breaks_a_plausibility_limit() -> None:
    """data.plausibility is generous: every flight of data/raw passes (glitches are damage)."""
    from mlfst.config import as_dict, compose_config

    cfg = as_dict(compose_config(conf_dir=RAW.parents[1] / "conf"))
    results = validate_paths([RAW], FlightRules.from_config(cfg))
    assert len(results) > 150
    glitches = [str(p) for problems in results.values() for p in problems if p.kind]
    assert glitches == []
