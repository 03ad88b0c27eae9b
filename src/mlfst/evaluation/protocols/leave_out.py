"""Leave one value out, defined: the split whose test flights are every flight with one
planned value (e.g. `altitude=100`: every flight planned at 100 m, the top edge of R1's
altitude grid) and whose training and validation flights have none. Stages `leave-out-train`
(the model on that split) and `leave-out` (it and every baseline on the held-out flights) run it;
`make studies` holds out other values (studies/dvc.yaml, `mlfst study leave-out`).

Leave-configuration-out (whole speed x payload x altitude plans held out,
`mlfst.data.split.split_configurations`) is no protocol any more: it removed almost nothing,
as every one of its test flights had a training flight with the same speed and altitude,
differing only in payload. Holding out a whole value of one plan column does remove it: no
training flight climbs to that altitude, or cruises at that speed, or was flown that day. At an
edge of the grid the test flights are an extrapolation.

Owns: PLAN_COLUMNS, `parse_held`, `held_name`, `leave_value_out`. Pure: reads no file.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from mlfst.data.split import SPLITS

PLAN_COLUMNS = ("speed", "altitude", "payload", "date")


def parse_held(held: str) -> tuple[str, str]:
    """`column=value` (e.g. `altitude=100`, `date=2019-07-15`) as (column, value)."""
    column, sep, value = str(held).partition("=")
    if not sep or column not in PLAN_COLUMNS or not value:
        raise ValueError(f"a held-out value is COLUMN=VALUE with COLUMN one of "
                         f"{', '.join(PLAN_COLUMNS)}, got {held!r}")
    return column, value


def held_name(held: str) -> str:
    """A folder name for a held-out value: `altitude=100` -> `altitude-100`."""
    column, value = parse_held(held)
    return f"{column}-{value}"


def _matches(values: pd.Series, value: str) -> np.ndarray:
    try:
        return np.isclose(values.astype(float).to_numpy(), float(value))
    except (TypeError, ValueError):
        return (values.astype(str) == value).to_numpy()


def leave_value_out(plans: pd.DataFrame, column: str, value: str,
                    fractions: Mapping[str, float], seed: int) -> dict[str, list[int]]:
    """Every flight whose plan `column` is `value` into test; the others into train and
    validation by the train and val fractions (shuffled with `seed`)."""
    held = _matches(plans[column], value)
    if not held.any():
        raise ValueError(f"no flight has {column} = {value} (values: "
                         f"{sorted(plans[column].dropna().astype(str).unique())})")
    rest = np.sort(plans.loc[~held, "flight"].astype(int).to_numpy())
    if len(rest) < 2:
        raise ValueError(f"holding out {column} = {value} leaves {len(rest)} flights to train on")
    rest = rest[np.random.default_rng(seed).permutation(len(rest))]
    share = fractions["val"] / (fractions["train"] + fractions["val"])
    n_val = min(max(1, int(round(len(rest) * share))), len(rest) - 1)
    out = {"train": rest[n_val:], "val": rest[:n_val],
           "test": plans.loc[held, "flight"].astype(int).to_numpy()}
    return {s: sorted(int(f) for f in out[s]) for s in SPLITS}
