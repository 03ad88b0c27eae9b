"""Reference predictors evaluated on exactly the model's test windows (displacements, metres)."""

from __future__ import annotations

import warnings

import numpy as np
from scipy.linalg import LinAlgWarning
from sklearn.linear_model import Ridge


def constant_velocity(vel_at_t: np.ndarray, hs: int, hz: float) -> np.ndarray:
    """Displacement (n, HS, 3) holding the ENU velocity at t for every future step."""
    dt = np.arange(1, hs + 1) / hz
    return vel_at_t[:, None, :] * dt[None, :, None]


def fit_ridge(x_train: np.ndarray, y_train: np.ndarray, alpha: float) -> Ridge:
    """Ridge regression from the flattened scaled window to the flattened displacements."""
    with warnings.catch_warnings():
        # near-constant channels (e.g. roll and pitch parts of the quaternion) make the normal
        # equations ill-conditioned; the ridge penalty is what keeps the solution stable
        warnings.simplefilter("ignore", LinAlgWarning)
        return Ridge(alpha=alpha).fit(x_train.reshape(len(x_train), -1),
                                      y_train.reshape(len(y_train), -1))


def predict_ridge(model: Ridge, x: np.ndarray, hs: int) -> np.ndarray:
    return model.predict(x.reshape(len(x), -1)).reshape(len(x), hs, 3)
