"""mlfst.data.download: unpacking and checking on small zips built here; the network is faked."""

from __future__ import annotations

import hashlib
import io
import json
import re
import struct
import urllib.error
import urllib.request
import zipfile
from pathlib import Path
from typing import Any

import pytest

from mlfst.data import download as dl
from mlfst.data.schema import FLIGHT_COLUMNS, PARAMETER_COLUMNS, DataError

PARAMETERS = ",".join(PARAMETER_COLUMNS) + "\n1,4.0,0.0,25,2019-05-06,15:56,R1\n" \
             "2,6.0,250.0,50,2019-05-06,16:08,R1\n"


def flight_csv(fid: int, columns: tuple[str, ...] = FLIGHT_COLUMNS) -> str:
    """A header and two numeric rows, distinct per flight so members differ."""
    rows = [",".join(columns)]
    for t in range(2):
        rows.append(",".join(str(fid * 100 + t + i / 10) for i in range(len(columns))))
    return "\n".join(rows) + "\n"


def make_zip(path: Path, members: dict[str, str],
             compression: int = zipfile.ZIP_DEFLATED) -> Path:
    with zipfile.ZipFile(path, "w", compression=compression) as zf:
        for name, text in members.items():
            zf.writestr(name, text)
    return path


def raw_dir(tmp_path: Path, members: dict[str, str]) -> Path:
    """A destination with parameters.csv and the flights of `members` unpacked."""
    dest = tmp_path / "raw"
    dest.mkdir()
    (dest / "parameters.csv").write_text(PARAMETERS)
    dl.unpack_flights(make_zip(tmp_path / "flights.zip", members), dest)
    return dest


# --- unpack_flights ----------------------------------------------------------------------------

def test_unpack_top_level_members(tmp_path: Path) -> None:
    zp = make_zip(tmp_path / "f.zip", {"2.csv": flight_csv(2), "10.csv": flight_csv(10)})
    out = dl.unpack_flights(zp, tmp_path / "raw")
    assert out == [tmp_path / "raw/flights/2.csv", tmp_path / "raw/flights/10.csv"]
    assert out[1].read_text() == flight_csv(10)
    assert not list((tmp_path / "raw/flights").glob(".*"))  # no temp files left behind


def test_unpack_members_in_one_folder(tmp_path: Path) -> None:
    zp = make_zip(tmp_path / "f.zip", {"flights/": "", "flights/1.csv": flight_csv(1),
                                       "flights/3.csv": flight_csv(3)})
    out = dl.unpack_flights(zp, tmp_path / "raw")
    assert [p.name for p in out] == ["1.csv", "3.csv"]
    assert (tmp_path / "raw/flights/3.csv").read_text() == flight_csv(3)


def test_unpack_ignores_macosx_and_non_csv(tmp_path: Path) -> None:
    zp = make_zip(tmp_path / "f.zip", {
        "flights/1.csv": flight_csv(1),
        "__MACOSX/flights/._1.csv": "\x00\x05resource fork",
        "__MACOSX/flights/notes.csv": "junk",
        "flights/README.txt": "not a flight",
        "flights/.DS_Store": "x",
    })
    out = dl.unpack_flights(zp, tmp_path / "raw")
    assert out == [tmp_path / "raw/flights/1.csv"]
    assert sorted(p.name for p in (tmp_path / "raw/flights").iterdir()) == ["1.csv"]


def test_truncated_zip(tmp_path: Path) -> None:
    good = make_zip(tmp_path / "good.zip", {f"{i}.csv": flight_csv(i) for i in range(1, 4)})
    data = good.read_bytes()
    cut = tmp_path / "flights.zip"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match="truncated or corrupt") as err:
        dl.unpack_flights(cut, tmp_path / "raw")
    assert str(cut) in str(err.value) and "download it again" in str(err.value)
    assert not (tmp_path / "raw/flights").exists()


def _data_offset(data: bytes, info: zipfile.ZipInfo) -> int:
    """Where a member's compressed bytes start: after its local header, name and extra field."""
    name_len, extra_len = struct.unpack("<HH", data[info.header_offset + 26:
                                                   info.header_offset + 30])
    return info.header_offset + 30 + name_len + extra_len


@pytest.mark.parametrize("compression", [zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED])
def test_corrupted_member(tmp_path: Path, compression: int) -> None:
    zp = make_zip(tmp_path / "flights.zip", {"1.csv": flight_csv(1), "2.csv": flight_csv(2)},
                  compression)
    with zipfile.ZipFile(zp) as zf:
        info = zf.getinfo("2.csv")
    data = bytearray(zp.read_bytes())
    start = _data_offset(bytes(data), info)
    # Flip bytes in the middle of the member's data: the central directory stays intact, so
    # only the CRC (or the deflate stream) can tell.
    for i in range(start + info.compress_size // 2, start + info.compress_size // 2 + 4):
        data[i] ^= 0xFF
    zp.write_bytes(bytes(data))
    with pytest.raises(DataError, match="truncated or corrupt") as err:
        dl.unpack_flights(zp, tmp_path / "raw")
    assert "download it again" in str(err.value)
    assert not (tmp_path / "raw/flights").exists()  # checked before anything is written


@pytest.mark.parametrize("name", ["flights/flight_1.csv", "1a.csv", "parameters.csv"])
def test_bad_member_name(tmp_path: Path, name: str) -> None:
    zp = make_zip(tmp_path / "f.zip", {"flights/1.csv": flight_csv(1), name: flight_csv(2)})
    with pytest.raises(DataError, match=re.escape("not named <flight id>.csv")) as err:
        dl.unpack_flights(zp, tmp_path / "raw")
    assert f"'{name}'" in str(err.value)


@pytest.mark.parametrize("name", ["../1.csv", "flights/../../2.csv", "/abs/3.csv"])
def test_path_traversal_refused(tmp_path: Path, name: str) -> None:
    zp = tmp_path / "f.zip"
    with zipfile.ZipFile(zp, "w") as zf:
        # ZipInfo keeps the name as given; writestr(str) would not let "/abs" through unchanged.
        zf.writestr(zipfile.ZipInfo(name), flight_csv(1))
    with pytest.raises(DataError, match="outside the destination") as err:
        dl.unpack_flights(zp, tmp_path / "raw" / "deep")
    assert name in str(err.value)
    assert not list(tmp_path.rglob("*.csv"))


def test_nested_too_deep_and_mixed_folders(tmp_path: Path) -> None:
    zp = make_zip(tmp_path / "a.zip", {"a/b/1.csv": flight_csv(1)})
    with pytest.raises(DataError, match="nested too deep"):
        dl.unpack_flights(zp, tmp_path / "raw")
    zp = make_zip(tmp_path / "b.zip", {"a/1.csv": flight_csv(1), "b/2.csv": flight_csv(2)})
    with pytest.raises(DataError, match="expected one folder"):
        dl.unpack_flights(zp, tmp_path / "raw")


def test_duplicate_and_empty(tmp_path: Path) -> None:
    zp = make_zip(tmp_path / "a.zip", {"7.csv": flight_csv(7), "007.csv": flight_csv(7)})
    with pytest.raises(DataError, match="flight 7 appears twice"):
        dl.unpack_flights(zp, tmp_path / "raw")
    zp = make_zip(tmp_path / "b.zip", {"readme.txt": "hi"})
    with pytest.raises(DataError, match="no flight CSVs"):
        dl.unpack_flights(zp, tmp_path / "raw")


# --- check_download ----------------------------------------------------------------------------

def test_check_download_accepts_good_layout(tmp_path: Path) -> None:
    dest = raw_dir(tmp_path, {"1.csv": flight_csv(1), "2.csv": flight_csv(2)})
    dl.check_download(dest)


def test_check_download_bad_flight_header(tmp_path: Path) -> None:
    columns = tuple(c for c in FLIGHT_COLUMNS if c != "wind_angle")
    dest = raw_dir(tmp_path, {"1.csv": flight_csv(1), "2.csv": flight_csv(2, columns)})
    with pytest.raises(DataError) as err:
        dl.check_download(dest)
    msg = str(err.value)
    assert str(dest / "flights" / "2.csv") in msg and "wind_angle" in msg
    assert err.value.column == "wind_angle"
    assert ",".join(FLIGHT_COLUMNS) in msg  # says what was expected


def test_check_download_extra_column(tmp_path: Path) -> None:
    dest = raw_dir(tmp_path, {"1.csv": flight_csv(1, (*FLIGHT_COLUMNS, "rssi"))})
    with pytest.raises(DataError, match=r"unexpected column.*rssi"):
        dl.check_download(dest)


def test_check_download_bad_parameters(tmp_path: Path) -> None:
    dest = raw_dir(tmp_path, {"1.csv": flight_csv(1)})
    (dest / "parameters.csv").write_text("flight;speed;payload\n1;4;0\n")
    with pytest.raises(DataError) as err:
        dl.check_download(dest)
    assert "parameters.csv" in str(err.value) and "missing column" in str(err.value)
    (dest / "parameters.csv").unlink()
    with pytest.raises(DataError, match="file not found"):
        dl.check_download(dest)


def test_check_download_no_flights(tmp_path: Path) -> None:
    (tmp_path / "parameters.csv").write_text(PARAMETERS)
    with pytest.raises(DataError, match="no flight CSVs"):
        dl.check_download(tmp_path)


# --- download, with the network faked ----------------------------------------------------------

def test_download_without_network(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    seen = []

    def offline(request: Any, *args: Any, **kwargs: Any) -> Any:
        seen.append(kwargs.get("timeout"))
        raise urllib.error.URLError("[Errno -3] Temporary failure in name resolution")

    monkeypatch.setattr(urllib.request, "urlopen", offline)
    with pytest.raises(DataError) as err:
        dl.download(tmp_path / "raw")
    msg = str(err.value)
    assert dl.API_URL in msg and "cannot download" in msg and "name resolution" in msg
    assert "\n" not in msg
    assert seen and seen[0] is not None  # a timeout is always given
    assert not list((tmp_path / "raw").iterdir())


class FakeResponse(io.BytesIO):
    def __init__(self, body: bytes) -> None:
        super().__init__(body)
        self.headers = {"Content-Length": str(len(body))}


def fake_figshare(tmp_path: Path, zip_bytes: bytes, md5: str | None = None) -> Any:
    bodies = {"https://x/parameters": PARAMETERS.encode(), "https://x/zip": zip_bytes}
    article = {"id": dl.ARTICLE_ID, "files": [
        {"name": "parameters.csv", "size": len(bodies["https://x/parameters"]),
         "download_url": "https://x/parameters"},
        {"name": "flights.zip", "size": len(zip_bytes), "download_url": "https://x/zip",
         "computed_md5": md5 or hashlib.md5(zip_bytes).hexdigest()},
    ]}
    bodies[dl.API_URL] = json.dumps(article).encode()

    def urlopen(request: urllib.request.Request, timeout: float | None = None) -> FakeResponse:
        return FakeResponse(bodies[request.full_url])

    return urlopen


def test_download_with_fake_figshare(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    zp = make_zip(tmp_path / "src.zip", {"flights/1.csv": flight_csv(1),
                                         "flights/2.csv": flight_csv(2)})
    monkeypatch.setattr(urllib.request, "urlopen", fake_figshare(tmp_path, zp.read_bytes()))
    dest = tmp_path / "raw"
    dl.download(dest)
    assert sorted(p.name for p in dest.iterdir()) == ["flights", "parameters.csv"]
    assert sorted(p.name for p in (dest / "flights").iterdir()) == ["1.csv", "2.csv"]
    assert (dest / "parameters.csv").read_text() == PARAMETERS
    assert "downloaded 2 flights" in capsys.readouterr().out


def test_download_md5_mismatch_leaves_no_file(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    zp = make_zip(tmp_path / "src.zip", {"1.csv": flight_csv(1)})
    monkeypatch.setattr(urllib.request, "urlopen",
                        fake_figshare(tmp_path, zp.read_bytes(), md5="0" * 32))
    dest = tmp_path / "raw"
    with pytest.raises(DataError, match="does not match its md5"):
        dl.download(dest)
    assert sorted(p.name for p in dest.iterdir()) == ["parameters.csv"]  # no zip, no temp file


def test_find_files_names_what_is_missing() -> None:
    with pytest.raises(DataError, match=r"no downloadable 'flights\.zip'.*parameters\.csv"):
        dl.find_files({"files": [{"name": "parameters.csv", "download_url": "u"}]})
