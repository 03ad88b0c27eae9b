"""Telemetry text, read one way at every door: files and streams to lines, and a header to columns.

`validate` and `prepare` (and so `evaluate --flights`), the monitor's files and stdin all read
their bytes through `Lines`, and map their header with `map_header`, so a file that one of them
reads, the others read the same way:

- gzip-compressed input is read (the magic bytes tell, not the name); bzip2, xz, zip, zstd and
  7z are refused by name, as is UTF-16 text;
- a UTF-8 byte-order mark is dropped; a line that is not UTF-8 is a bad row of its own;
- a line longer than MAX_LINE_BYTES (no telemetry row is) is skipped with its length, without
  holding it in memory, so a 1 MB line on a stream costs a message, not the stream;
- a header's names are stripped of blanks and quotes; a name that matches a known column but for
  its case is read as that column; a column no reader knows is ignored (with a warning).

What a row must be, once read, is `mlfst.data.rules`.
"""

from __future__ import annotations

import gzip
import io
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import IO

from mlfst.data.schema import DataError

MAX_LINE_BYTES = 1 << 16     # 64 KiB: a telemetry row is about 300 bytes
BOM = b"\xef\xbb\xbf"
# magic bytes of formats that are not CSV text
REFUSED = ((b"BZh", "bzip2"), (b"\xfd7zXZ\x00", "xz"), (b"PK\x03\x04", "zip"),
           (b"\x28\xb5\x2f\xfd", "zstd"), (b"7z\xbc\xaf\x27\x1c", "7z"),
           (b"\xff\xfe", "UTF-16"), (b"\xfe\xff", "UTF-16"))
GZIP = b"\x1f\x8b"
# optional columns beside the CMU per-flight ones that readers use
DRONE_COLUMN, GROUND_COLUMN = "drone", "ground_alt"


def _peekable(stream: IO[bytes]) -> io.BufferedReader:
    return stream if hasattr(stream, "peek") else io.BufferedReader(stream)  # type: ignore


def open_stream(stream: IO[bytes], source: str) -> IO[bytes]:
    """The stream's bytes, decompressed when it is gzip; a DataError naming any other
    compression (or UTF-16 text) that it is."""
    buffered = _peekable(stream)
    head = buffered.peek(8)[:8]
    if head.startswith(GZIP):
        unzipped = gzip.GzipFile(fileobj=buffered, mode="rb")
        try:
            _refuse_binary(unzipped.peek(1 << 12), source)
        except (gzip.BadGzipFile, EOFError, zlib.error) as exc:
            raise DataError(source, f"gzip data is corrupt or cut ({exc})") from exc
        return unzipped  # type: ignore[return-value]
    for magic, name in REFUSED:
        if head.startswith(magic):
            what = ("UTF-16 text: save it as UTF-8" if name == "UTF-16"
                    else f"a {name}-compressed file: decompress it first (gzip is read as it is)")
            raise DataError(source, f"{what}; expected CSV text")
    _refuse_binary(buffered.peek(1 << 12), source)
    return buffered


def _refuse_binary(head: bytes, source: str) -> None:
    """A DataError when the first bytes hold a NUL, which no CSV text does."""
    nul = head.find(b"\x00")
    if nul >= 0:
        line = head[:nul].count(b"\n") + 1
        raise DataError(source, f"not UTF-8 text: binary data (a NUL byte at byte {nul + 1}): a "
                                "corrupted or binary file? expected a CSV", row=line)


@dataclass
class Lines:
    """The text lines of a stream as they arrive, numbered from 1 (`line`: the last one given).

    A line that cannot be a row (over-long, not UTF-8) is given as "" and listed in `skipped`
    with why, so that the reader's consumer can say so; `take_skipped` hands them over.
    """

    stream: IO[bytes]
    source: str
    max_line: int = MAX_LINE_BYTES
    line: int = 0
    skipped: list[tuple[int, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.stream = open_stream(self.stream, self.source)

    def take_skipped(self) -> list[tuple[int, str]]:
        out, self.skipped = self.skipped, []
        return out

    def _text(self, raw: bytes) -> str:
        self.line += 1
        if len(raw) > self.max_line:
            return self._too_long(len(raw))
        if self.line == 1 and raw.startswith(BOM):
            raw = raw[len(BOM):]
        try:
            return raw.decode("utf-8").rstrip("\r")
        except UnicodeDecodeError as exc:
            self.skipped.append((self.line, f"not UTF-8 text (byte {exc.start + 1} of the line "
                                            f"is 0x{raw[exc.start]:02x}): a corrupt line"))
            return ""

    def _block(self, block: bytes) -> list[str]:
        """The lines of a block of whole lines: decoded at once when it is all UTF-8 and no
        line is over-long (the usual block), line by line otherwise."""
        try:
            text = block.decode("utf-8")
        except UnicodeDecodeError:
            return [self._text(raw) for raw in block.split(b"\n")]
        lines = text.split("\n")
        if len(block) > self.max_line and max(map(len, lines)) * 4 > self.max_line:
            return [self._text(raw) for raw in block.split(b"\n")]
        if self.line == 0 and lines[0].startswith("\ufeff"):
            lines[0] = lines[0][1:]
        if "\r" in text:
            lines = [line.rstrip("\r") for line in lines]
        self.line += len(lines)
        return lines

    def _too_long(self, n: int) -> str:
        self.skipped.append((self.line, f"a line of {n:,} bytes, over the {self.max_line:,} a "
                                        "telemetry row can be: a corrupt or binary line"))
        return ""

    def _chunks(self, size: int) -> Iterator[bytes]:
        read = getattr(self.stream, "read1", self.stream.read)
        try:
            while chunk := read(size):
                yield chunk
        except (gzip.BadGzipFile, EOFError, zlib.error) as exc:
            raise DataError(self.source, f"gzip data is corrupt or cut after line {self.line} "
                                         f"({exc})") from exc

    def batches(self, size: int = 1 << 16) -> Iterator[list[str]]:
        """Complete lines as they arrive (one read1 returns what is there: a burst is one
        batch); an over-long line is dropped as it streams by, never held whole."""
        rest, dropping, dropped = b"", False, 0
        for chunk in self._chunks(size):
            out: list[str] = []
            if dropping:
                nl = chunk.find(b"\n")
                if nl < 0:
                    dropped += len(chunk)
                    continue
                self.line += 1
                out.append(self._too_long(dropped + nl))
                chunk, dropping = chunk[nl + 1:], False
            buf = rest + chunk
            cut = buf.rfind(b"\n")
            if cut >= 0:
                out += self._block(buf[:cut])
            rest = buf[cut + 1:]
            if len(rest) > self.max_line:
                dropping, dropped, rest = True, len(rest), b""
            if out:
                yield out
        if dropping:
            self.line += 1
            yield [self._too_long(dropped)]
        elif rest.strip():
            yield [self._text(rest)]


def open_path(path: str, source: str | None = None) -> Lines:
    """`Lines` of a file; an OSError (missing, a folder, no permission, a link loop) as one
    DataError naming the path and the cause."""
    try:
        f = open(path, "rb")  # noqa: SIM115 (the caller closes it, through .stream)
    except OSError as exc:
        raise DataError(path, os_cause(exc)) from exc
    return Lines(f, source or path)


def os_cause(exc: OSError) -> str:
    """What the operating system said, in words: 'permission denied', 'no space left on
    device', 'too many levels of symbolic links', ..."""
    if isinstance(exc, FileNotFoundError):
        return "file not found"
    return (exc.strerror or str(exc)).lower()


@dataclass(frozen=True)
class Header:
    """A header mapped to the columns a reader knows: where each is, and what else is there."""

    names: list[str]                 # as read, cleaned (stripped of blanks and quotes)
    index: dict[str, int]            # known column -> its field
    unknown: list[str]               # the names of the columns no reader here knows
    renamed: list[tuple[str, str]]   # (as written, read as): a case that differs
    duplicated: list[str]

    def missing(self, expected: Sequence[str]) -> list[str]:
        return [c for c in expected if c not in self.index]

    def warning(self) -> str | None:
        """The one line that says which columns are ignored or read under another case."""
        parts = []
        if self.unknown:
            parts.append(f"column(s) {', '.join(repr(c) for c in self.unknown)} unknown: "
                         "ignored")
        if self.renamed:
            parts.append(", ".join(f"{a!r} read as {b!r}" for a, b in self.renamed))
        return "; ".join(parts) or None


def clean_name(name: str) -> str:
    return name.strip().strip('"').strip("'").strip()


def map_header(fields: Sequence[str], expected: Sequence[str],
               optional: Sequence[str] = ()) -> Header:
    """The header's fields mapped to the expected and optional columns (case-insensitively
    where no field has the exact name)."""
    names = [clean_name(f) for f in fields]
    known = [*expected, *optional]
    lower = {c.lower(): c for c in known}
    index: dict[str, int] = {}
    unknown, renamed, seen = [], [], []
    for i, name in enumerate(names):
        column = name if name in known else lower.get(name.lower())
        if column is None or (column != name and column in names):
            if name:
                unknown.append(name)
            continue
        if column in index:
            seen.append(column)
            continue
        if column != name:
            renamed.append((name, column))
        index[column] = i
    return Header(names, index, unknown, renamed, sorted(set(seen)))
