"""Tolerant reading of CAN logs around ``can.LogReader``.

Any format python-can reads (candump ``-L`` ``.log``, ``.asc``, ``.blf``, ``.trc``, ``.csv``,
``.mf4``, each optionally ``.gz``). A malformed line of a text log is counted and skipped: a
candump ``-L`` log is parsed line by line (``parse_candump_line``, the replay's hot path); any
other text reader is restarted on the rest of the file, after a replay of the header lines it
had parsed, so its header state (number base, time format, columns) is the same. A corrupt
binary log stops at the damage (counted, ``truncated``). Problems the user must fix (missing
file, unknown format) raise ``LogError`` with one line; nothing here raises a traceback on bad
content.
"""

from __future__ import annotations

import contextlib
import gzip
import io
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
from can.io.canutils import CanutilsLogReader
from can.io.generic import TextIOMessageReader
from can.io.player import MESSAGE_READERS


class LogError(Exception):
    """The log cannot be read at all; ``str()`` is one line naming the file."""


@dataclass
class LogStats:
    frames: int = 0
    malformed: int = 0  #: lines (or records) skipped
    truncated: bool = False  #: a binary log ended in damage
    examples: list[str] = field(default_factory=list)  #: first few ``line N: reason``

    def note(self, where: str, reason: str) -> None:
        self.malformed += 1
        if len(self.examples) < 5:
            self.examples.append(f"{where}: {reason}")


class _LineFeed:
    """A text file as a line iterator that counts lines and can replay a header first."""

    def __init__(self, f: Any, head: list[str] | None = None, lines: int = 0) -> None:
        self._f = f
        self._head = list(head or [])
        self.lines = lines
        self.record: list[str] | None = None
        self.last = ""

    def __iter__(self) -> _LineFeed:
        return self

    def __next__(self) -> str:
        if self._head:
            line = self._head.pop(0)
        else:
            line = next(self._f)
            self.lines += 1
        if self.record is not None:
            self.record.append(line)
        self.last = line
        return line

    def readline(self) -> str:
        try:
            return next(self)
        except StopIteration:
            return ""

    def close(self) -> None:  # the reader's stop(); the owner closes the file
        pass

    def __getattr__(self, name: str) -> Any:
        return getattr(self._f, name)


def _reader_class(path: Path) -> tuple[type, bool]:
    suffixes = [s.lower() for s in path.suffixes]
    gz = bool(suffixes) and suffixes[-1] == ".gz"
    suffix = suffixes[-2] if gz and len(suffixes) >= 2 else (suffixes[-1] if suffixes else "")
    cls = MESSAGE_READERS.get(suffix)
    if cls is None:
        known = ", ".join(sorted(MESSAGE_READERS))
        raise LogError(f"{path}: unknown log format {suffix or '(no suffix)'!r} (known: {known})")
    return cls, gz


class TolerantLog:
    """Iterate ``can.Message`` from a log, skipping what cannot be parsed (see ``stats``)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise LogError(f"{self.path}: no such file")
        if self.path.is_dir():
            raise LogError(f"{self.path}: is a directory, not a log")
        self.cls, self.gz = _reader_class(self.path)
        self.text = issubclass(self.cls, TextIOMessageReader)
        self.stats = LogStats()
        self.size = self.path.stat().st_size
        self._raw: Any = None

    def progress(self) -> float | None:
        """Fraction of the file read so far (approximate), when known."""
        raw = self._raw
        if raw is None or not self.size:
            return None
        try:
            return min(1.0, raw.tell() / self.size)
        except (OSError, ValueError):
            return None

    def __iter__(self) -> Iterator[can.Message]:
        if not self.text:
            return self._binary()
        if self.cls is CanutilsLogReader:
            return self._stateless()
        return self._text()

    def _stateless(self) -> Iterator[can.Message]:
        """candump -L, one frame per line and no header: ``parse_candump_line`` per line, so a
        malformed line is counted with its number and the next line is read as usual."""
        f = self._open()
        stats = self.stats
        n = 0
        try:
            try:
                for n, line in enumerate(f, 1):
                    try:
                        msg = parse_candump_line(line)
                    except Exception as e:
                        stats.note(f"line {n}", _reason(e, line))
                        continue
                    if msg is not None:
                        stats.frames += 1
                        yield msg
            except (EOFError, gzip.BadGzipFile) as e:
                stats.truncated = True
                stats.note(f"line {n + 1}", f"file ends in damage: {e}")
        except OSError as e:
            raise LogError(f"{self.path}: cannot read: {e.strerror or e}") from None
        finally:
            f.close()

    def _open(self) -> Any:
        raw = open(self.path, "rb")  # noqa: SIM115 - closed in _text
        self._raw = raw
        src: Any = gzip.GzipFile(fileobj=raw, mode="rb") if self.gz else raw
        return io.TextIOWrapper(src, encoding="utf-8", errors="replace", newline=None)

    def _text(self) -> Iterator[can.Message]:
        f = self._open()
        try:
            header: list[str] | None = None
            feed = _LineFeed(f)
            feed.record = []
            while True:
                start = feed.lines
                try:
                    for msg in self.cls(feed):
                        if header is None:
                            rec = feed.record or []
                            header = rec[:-1]
                            feed.record = None
                        self.stats.frames += 1
                        yield msg
                    return
                except (EOFError, gzip.BadGzipFile) as e:
                    self.stats.truncated = True
                    self.stats.note(f"line {feed.lines}", f"file ends in damage: {e}")
                    return
                except Exception as e:
                    self.stats.note(f"line {feed.lines}", _reason(e, feed.last))
                    if feed.lines == start:
                        return  # no line consumed: give up rather than loop
                    if header is None:
                        header = []
                        feed.record = None
                    feed = _LineFeed(f, head=header, lines=feed.lines)
        except OSError as e:
            raise LogError(f"{self.path}: cannot read: {e.strerror or e}") from None
        finally:
            f.close()

    def _binary(self) -> Iterator[can.Message]:
        try:
            reader = self.cls(str(self.path))
        except Exception as e:
            raise LogError(f"{self.path}: cannot read as {self.cls.__name__}: {e}") from None
        self._raw = getattr(reader, "file", None)
        try:
            for msg in reader:
                self.stats.frames += 1
                yield msg
        except Exception as e:
            self.stats.truncated = True
            self.stats.note(f"record {self.stats.frames + 1}", f"log ends in damage: {e}")
        finally:
            with contextlib.suppress(Exception):
                reader.stop()


_new_message = can.Message.__new__


def parse_candump_line(line: str) -> can.Message | None:
    """One line of a candump ``-L`` log as python-can's ``CanutilsLogReader`` reads it (None for
    a blank line); raises ``ValueError`` on a malformed line.

    A classical data frame, ``(TS) CHAN ID#HEX [R|T]``, nearly every line of a vehicle log, is
    parsed here into a ``can.Message`` built without its checking ``__init__`` (4x faster than
    the reader's per-byte loop); every other form (CAN FD ``##``, remote ``#R``, error frames,
    odd digit counts) goes to ``CanutilsLogReader`` itself, so the result is always the one
    python-can gives."""
    parts = line.split()
    n = len(parts)
    if n == 3:
        is_rx = True
    elif n == 4 and parts[3] in _DIRECTIONS:
        is_rx = parts[3] in "rR"
    else:
        return _parse_by_python_can(line)
    stamp, chan, frame = parts[0], parts[1], parts[2]
    ident, sep, hexdata = frame.partition("#")
    try:
        can_id = int(ident, 16)
        data = bytearray.fromhex(hexdata)
    except ValueError:
        return _parse_by_python_can(line)
    if not sep or not 0 <= can_id <= 0x1FFFFFFF:
        return _parse_by_python_can(line)
    m = _new_message(can.Message)
    m.timestamp = float(stamp[1:-1])
    m.arbitration_id = can_id
    m.is_extended_id = len(ident) > 3
    m.is_remote_frame = False
    m.is_error_frame = False
    m.channel = int(chan) if chan.isdigit() else chan
    m.dlc = len(data)
    m.data = data
    m.is_fd = False
    m.is_rx = is_rx
    m.bitrate_switch = False
    m.error_state_indicator = False
    return m


_DIRECTIONS = frozenset("rRtT")


def _parse_by_python_can(line: str) -> can.Message | None:
    for msg in CanutilsLogReader(io.StringIO(line)):
        return msg
    return None


def _reason(e: Exception, line: str) -> str:
    text = line.strip()
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{type(e).__name__}: {e} in {text!r}"
