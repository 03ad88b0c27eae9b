"""Autopilot logs and mapped CSVs as CMU per-flight step tables: the one door for them.

`log_kind(path)` says whether a file is a log and which (by its first bytes, the name's suffix
where the bytes do not tell: a tlog has no magic); `read_log(path)` gives its `LogTable`, the
CMU columns with what was read from where. `mlfst.data.columns.parse_flight` calls it for every
file that is not a CMU CSV, so validate, prepare (and `evaluate --flights`) and the monitor read
logs through the checks that CSVs get.

- `.bin` (ArduPilot DataFlash): `dataflash.read_dataflash` (pymavlink);
- `.ulg` (PX4 ULog): `ulog.read_ulog` (pyulog);
- `.tlog` (MAVLink telemetry log): `tlog.read_tlog` (pymavlink);
- a CSV with a column map beside it (`<name>.map.yaml`, or `columns.yaml` in its folder):
  `mapped.read_mapped`.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable
from pathlib import Path

from mlfst.data.logs.channels import LogTable, to_table
from mlfst.data.plausibility import Limits
from mlfst.data.schema import DataError

LOG_SUFFIXES = {".bin": "dataflash", ".ulg": "ulog", ".tlog": "tlog"}
ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_MAGIC = b"\xa3\x95\x80"   # the first record: the FMT of FMT


def map_file(path: Path) -> Path | None:
    """The column map of a CSV: `<stem>.map.yaml` beside it, else `columns.yaml` in its folder."""
    for candidate in (path.with_suffix(".map.yaml"), path.parent / "columns.yaml"):
        if candidate.is_file():
            return candidate
    return None


def log_kind(path: str | Path) -> str | None:
    """'dataflash', 'ulog', 'tlog' or 'mapped' for a file read here, None for a CMU CSV (or
    anything else, which the CSV reader then refuses with its own message)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError:
        return None
    if head.startswith(ULOG_MAGIC):
        return "ulog"
    if head.startswith(DATAFLASH_MAGIC):
        return "dataflash"
    suffix = path.suffix.lower()
    if suffix in LOG_SUFFIXES:
        return LOG_SUFFIXES[suffix]
    if suffix == ".csv" and map_file(path) is not None:
        return "mapped"
    return None


def read_log(path: str | Path, limits: Limits | None = None) -> LogTable:
    """The CMU step table of a log (a DataError naming the file, the message or field and what
    was expected when it cannot be read). A file read again unchanged is not parsed again
    (validate, the model's choice and prepare read the same logs)."""
    path = Path(path)
    stat = path.stat()
    return _read_log(str(path), stat.st_mtime_ns, stat.st_size, limits)


def missing_channels(paths: Iterable[str | Path]) -> dict[str, list[str]]:
    """file -> the channel groups (battery, wind) it lacks, of the logs among the files and
    folders (one level, and flights/) given; a log that cannot be read lacks nothing here
    (its error is the reader's, where it is read)."""
    out: dict[str, list[str]] = {}
    for path in map(Path, paths):
        files = [path]
        if path.is_dir():
            files = sorted(p for d in (path, path / "flights") if d.is_dir()
                           for p in d.iterdir() if p.is_file())
        for f in files:
            if log_kind(f) is None:
                continue
            try:
                out[str(f)] = list(read_log(f).missing)
            except DataError:
                continue
    return out


@functools.lru_cache(maxsize=32)
def _read_log(file: str, mtime_ns: int, size: int, limits: Limits | None) -> LogTable:
    del mtime_ns, size   # the cache key: a changed file is read again
    path = Path(file)
    kind = log_kind(path)
    if kind == "dataflash":
        from mlfst.data.logs.dataflash import read_dataflash

        return to_table(read_dataflash(path), limits)
    if kind == "ulog":
        from mlfst.data.logs.ulog import read_ulog

        return to_table(read_ulog(path), limits)
    if kind == "tlog":
        from mlfst.data.logs.tlog import read_tlog

        return to_table(read_tlog(path), limits)
    if kind == "mapped":
        from mlfst.data.logs.mapped import read_mapped

        return read_mapped(path, map_file(path), limits)   # type: ignore[arg-type]
    raise ValueError(f"{path}: not a log this package reads")


__all__ = ["LOG_SUFFIXES", "LogTable", "log_kind", "missing_channels", "read_log"]
