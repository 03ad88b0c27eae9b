"""Retrying the MLflow calls that meet the project's shared sqlite store (mlflow.db) locked.

Workers write to one MLflow store at once; sqlite's busy timeout covers most waits, but a
transaction that must upgrade its lock fails at once. (A server or the Optuna storages need
none of this: PostgreSQL and the journal file take concurrent writers.)
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


def with_retry(fn: Callable[..., T], *args: Any, attempts: int = 8, **kwargs: Any) -> T:
    """Call fn, retrying while the sqlite store is locked by another worker."""
    for i in range(attempts):
        try:
            return fn(*args, **kwargs)
        except Exception as exc:
            if "locked" not in str(exc).lower() or i == attempts - 1:
                raise
            time.sleep(0.2 * 2 ** i)
    raise AssertionError("unreachable")
