"""`mlfst data-download`: the official CMU flights from figshare into data/raw.

The dataset is figshare article 12683453, "Data Collected with Package Delivery Quadcopter
Drone" (https://doi.org/10.1184/R1/12683453). Its `flights.zip` is unpacked to
`<dest>/flights/<id>.csv` beside `<dest>/parameters.csv`, the layout `mlfst prepare` reads.

The network part (`download`) is thin; unpacking and checking (`unpack_flights`,
`check_download`) work on local files only, so they are tested without a network.
"""

from __future__ import annotations

import csv
import hashlib
import http.client
import json
import re
import shutil
import urllib.error
import urllib.request
import zipfile
import zlib
from pathlib import Path, PurePosixPath
from typing import Any

from tqdm import tqdm

from mlfst.atomic import atomic_path
from mlfst.data.schema import FLIGHT_COLUMNS, PARAMETER_COLUMNS, DataError
from mlfst.paths import resolve

ARTICLE_ID = 12683453
DOI_URL = "https://doi.org/10.1184/R1/12683453"
API_URL = f"https://api.figshare.com/v2/articles/{ARTICLE_ID}"
FILES = ("parameters.csv", "flights.zip")
TIMEOUT_S = 60.0  # per blocking socket operation, not for the whole transfer
CHUNK = 1 << 20
_USER_AGENT = "mlfst-data-download (+https://doi.org/10.1184/R1/12683453)"
_FLIGHT_NAME = re.compile(r"^(\d+)\.csv$", re.IGNORECASE)
# What a failing connection can raise: refused/DNS (URLError), timeouts and resets (OSError),
# a connection cut mid-body (IncompleteRead and other HTTPException).
_NETWORK_ERRORS = (urllib.error.URLError, OSError, http.client.HTTPException)


class DownloadError(DataError):
    """The dataset could not be fetched. A DataError, so the CLI prints it as one line."""


# --- unpacking and checking: local files only --------------------------------------------------

def _corrupt(zip_path: Path, detail: object) -> DataError:
    return DataError(zip_path, f"the zip is truncated or corrupt ({detail}): delete it and "
                               f"download it again (mlfst data-download, or {DOI_URL})")


def _is_ignored(name: str) -> bool:
    """macOS resource forks, folders and anything that is not a CSV are not flights."""
    parts = PurePosixPath(name).parts
    return (not parts or name.endswith("/") or "__MACOSX" in parts
            or parts[-1].startswith("._") or not parts[-1].lower().endswith(".csv"))


def _is_unsafe(name: str) -> bool:
    """A member that would land outside the destination if extracted by its own path."""
    path = PurePosixPath(name.replace("\\", "/"))
    return path.is_absolute() or ".." in path.parts or re.match(r"^[A-Za-z]:", name) is not None


def _flight_members(zip_path: Path, zf: zipfile.ZipFile) -> dict[int, zipfile.ZipInfo]:
    """The flight CSVs by id, after checking names, layout and path safety."""
    members: dict[int, zipfile.ZipInfo] = {}
    folders: set[PurePosixPath] = set()
    for info in zf.infolist():
        if _is_unsafe(info.filename):
            raise DataError(zip_path, f"member '{info.filename}' points outside the destination "
                                      "folder; refusing to extract it")
        if _is_ignored(info.filename):
            continue
        path = PurePosixPath(info.filename)
        match = _FLIGHT_NAME.match(path.name)
        if match is None:
            raise DataError(zip_path, f"member '{info.filename}' is not named <flight id>.csv")
        if len(path.parts) > 2:
            raise DataError(zip_path, f"member '{info.filename}' is nested too deep: expected "
                                      "<id>.csv at the top level or inside one folder")
        folders.add(path.parent)
        fid = int(match.group(1))
        if fid in members:
            raise DataError(zip_path, f"flight {fid} appears twice: '{members[fid].filename}' "
                                      f"and '{info.filename}'")
        members[fid] = info
    if len(folders) > 1:
        names = ", ".join(sorted(f"'{f}/'" if str(f) != "." else "the top level" for f in folders))
        raise DataError(zip_path, f"flight CSVs are spread over {names}: expected one folder")
    if not members:
        raise DataError(zip_path, "no flight CSVs (<flight id>.csv) in the zip")
    return members


def _extract(zf: zipfile.ZipFile, info: zipfile.ZipInfo, target: Path) -> None:
    # Through atomic_path, so an interrupted run never leaves half a flight CSV behind.
    with atomic_path(target) as tmp, zf.open(info) as src, open(tmp, "wb") as dst:
        shutil.copyfileobj(src, dst, CHUNK)


def unpack_flights(zip_path: Path, dest: Path) -> list[Path]:
    """Extract the per-flight CSVs of `zip_path` into `dest/flights/<id>.csv`, sorted by id.

    Members may be `<id>.csv` at the top level or inside one folder; `__MACOSX/` and non-CSV
    members are skipped. The whole archive is CRC-checked before anything is written.
    """
    zip_path, dest = Path(zip_path), Path(dest)
    if not zip_path.exists():
        raise DataError(zip_path, "file not found")
    try:
        with zipfile.ZipFile(zip_path) as zf:
            members = _flight_members(zip_path, zf)
            bad = zf.testzip()  # reads every member: catches CRC errors before writing
            if bad is not None:
                raise _corrupt(zip_path, f"CRC check failed for member '{bad}'")
            out = []
            for fid in sorted(members):
                target = dest / "flights" / f"{fid}.csv"
                _extract(zf, members[fid], target)
                out.append(target)
    except (zipfile.BadZipFile, zlib.error, EOFError) as exc:
        # BadZipFile: no central directory (cut short) or bad CRC; zlib/EOF: damaged deflate data.
        raise _corrupt(zip_path, exc) from exc
    return out


def _read_header(path: Path) -> list[str]:
    if not path.exists():
        raise DataError(path, "file not found")
    # utf-8-sig: tolerate a byte-order mark that spreadsheet tools add.
    with open(path, newline="", encoding="utf-8-sig") as f:
        row = next(csv.reader(f), None)
    if not row:
        raise DataError(path, "empty file: expected a header and rows")
    return [c.strip() for c in row]


def _check_header(path: Path, expected: tuple[str, ...]) -> None:
    """The header has exactly the expected columns (in any order, as the readers accept)."""
    found = _read_header(path)
    want = ",".join(expected)
    missing = [c for c in expected if c not in found]
    if missing:
        raise DataError(path, f"missing column(s) {', '.join(missing)}: expected the header "
                              f"{want}", column=missing[0])
    extra = [c for c in found if c not in expected]
    if extra:
        raise DataError(path, f"unexpected column(s) {', '.join(extra)}: expected the header "
                              f"{want}", column=extra[0])
    dupes = sorted({c for c in found if found.count(c) > 1})
    if dupes:
        raise DataError(path, f"column(s) {', '.join(dupes)} appear more than once: expected "
                              f"the header {want}", column=dupes[0])


def check_download(dest: Path) -> None:
    """`dest` holds parameters.csv and flights/<id>.csv with the CMU headers, or DataError."""
    dest = Path(dest)
    _check_header(dest / "parameters.csv", PARAMETER_COLUMNS)
    flights = sorted((dest / "flights").glob("*.csv"))
    if not flights:
        raise DataError(dest / "flights", "no flight CSVs: expected flights/<flight id>.csv")
    for path in flights:
        _check_header(path, FLIGHT_COLUMNS)


# --- network -----------------------------------------------------------------------------------

def _open(url: str, timeout: float) -> Any:
    request = urllib.request.Request(url, headers={"User-Agent": _USER_AGENT})
    try:
        return urllib.request.urlopen(request, timeout=timeout)
    except _NETWORK_ERRORS as exc:
        raise _unreachable(url, exc) from exc


def _unreachable(url: str, exc: BaseException) -> DownloadError:
    reason = getattr(exc, "reason", None) or exc
    return DownloadError(url, f"cannot download ({reason}): check the internet connection, or "
                              f"fetch flights.zip and parameters.csv by hand from {DOI_URL}")


def fetch_article(url: str = API_URL, timeout: float = TIMEOUT_S) -> dict[str, Any]:
    """The figshare article metadata (its `files` list has name, size, md5, download_url)."""
    with _open(url, timeout) as resp:
        try:
            body = resp.read()
        except _NETWORK_ERRORS as exc:
            raise _unreachable(url, exc) from exc
    try:
        article = json.loads(body)
    except (ValueError, UnicodeDecodeError) as exc:
        raise DownloadError(url, f"the answer is not JSON ({exc})") from exc
    if not isinstance(article, dict) or not isinstance(article.get("files"), list):
        raise DownloadError(url, "the answer has no 'files' list: expected figshare article "
                                 "metadata")
    return article


def find_files(article: dict[str, Any], names: tuple[str, ...] = FILES,
               url: str = API_URL) -> dict[str, dict[str, Any]]:
    """The article's file entries for `names`, each with a download_url."""
    by_name = {f.get("name"): f for f in article["files"] if isinstance(f, dict)}
    out = {}
    for name in names:
        entry = by_name.get(name)
        if entry is None or not entry.get("download_url"):
            listed = ", ".join(sorted(str(n) for n in by_name)) or "none"
            raise DownloadError(url, f"the article has no downloadable '{name}' (files: {listed})")
        out[name] = entry
    return out


def _md5(path: Path) -> str:
    digest = hashlib.md5()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(CHUNK), b""):
            digest.update(block)
    return digest.hexdigest()


def _expected_md5(entry: dict[str, Any]) -> str | None:
    return entry.get("computed_md5") or entry.get("supplied_md5") or None


def _stream(url: str, tmp: Path, size: int | None, name: str, timeout: float) -> None:
    with _open(url, timeout) as resp, open(tmp, "wb") as out:
        total = size or int(resp.headers.get("Content-Length") or 0) or None
        with tqdm(total=total, unit="B", unit_scale=True, unit_divisor=1024, desc=name) as bar:
            try:
                while block := resp.read(CHUNK):
                    out.write(block)
                    bar.update(len(block))
            except _NETWORK_ERRORS as exc:
                raise _unreachable(url, exc) from exc


def fetch_file(entry: dict[str, Any], target: Path, timeout: float = TIMEOUT_S) -> bool:
    """Download one article file to `target`; False if an identical copy is already there.

    The bytes go to a temporary file beside `target`, renamed over it only once complete and
    matching figshare's size and md5, so a cut connection never leaves a partial file.
    """
    url, name = entry["download_url"], entry.get("name", target.name)
    size, md5 = entry.get("size"), _expected_md5(entry)
    if md5 and target.exists() and _md5(target) == md5:
        return False
    with atomic_path(target) as tmp:
        _stream(url, tmp, size, name, timeout)
        got = tmp.stat().st_size
        if size and got != size:
            raise DownloadError(url, f"the download of {name} stopped at {got} of {size} bytes: "
                                     "run it again")
        if md5 and _md5(tmp) != md5:
            raise DownloadError(url, f"{name} does not match its md5 {md5}: run it again")
    return True


def download(dest: str | Path, timeout: float = TIMEOUT_S) -> None:
    """Fetch flights.zip and parameters.csv into `dest`, unpack to dest/flights, check them."""
    dest = resolve(dest)
    dest.mkdir(parents=True, exist_ok=True)
    entries = find_files(fetch_article(API_URL, timeout))
    fetch_file(entries["parameters.csv"], dest / "parameters.csv", timeout)
    zip_path = dest / "flights.zip"
    fetch_file(entries["flights.zip"], zip_path, timeout)
    try:
        flights = unpack_flights(zip_path, dest)
    except DataError:
        zip_path.unlink(missing_ok=True)  # a bad zip must not be reused by the next run
        raise
    check_download(dest)
    # data/raw is a DVC output: keep only the layout `prepare` reads, not the archive.
    zip_path.unlink()
    print(f"downloaded {len(flights)} flights and parameters.csv into {dest}")
