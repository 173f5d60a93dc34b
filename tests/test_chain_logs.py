"""Tolerant log reading: every python-can format, malformed lines counted and skipped."""

from __future__ import annotations

import gzip
from pathlib import Path

import can
import pytest

from canmass.shell.logs import LogError, TolerantLog
from chain_synth import ROOT

RAV4_LOG = ROOT / "tests" / "data" / "real" / "rav4_seg40_bus0.candump.log"


@pytest.fixture(scope="module")
def msgs() -> list[can.Message]:
    out = []
    for i, m in enumerate(can.LogReader(str(RAV4_LOG))):
        if i >= 300:
            break
        out.append(m)
    return out


def _write(path: Path, msgs) -> Path:
    with can.Logger(str(path)) as w:
        for m in msgs:
            w.on_message_received(m)
    return path


def _same(a: can.Message, b: can.Message) -> bool:
    return (
        a.arbitration_id == b.arbitration_id
        and bytes(a.data) == bytes(b.data)
        and abs(a.timestamp - b.timestamp) < 1e-3
    )


@pytest.mark.parametrize("suffix", [".log", ".asc", ".csv", ".trc", ".blf", ".log.gz"])
def test_every_format_round_trips(tmp_path, msgs, suffix) -> None:
    path = tmp_path / f"x{suffix}"
    if suffix == ".log.gz":
        _write(tmp_path / "x.log", msgs)
        path.write_bytes(gzip.compress((tmp_path / "x.log").read_bytes()))
    else:
        _write(path, msgs)
    log = TolerantLog(path)
    got = list(log)
    assert log.stats.frames == len(got) == len(msgs)
    assert log.stats.malformed == 0 and not log.stats.truncated
    if suffix not in (".asc", ".trc", ".blf"):  # relative (or re-based) time bases
        assert all(_same(a, b) for a, b in zip(got, msgs, strict=True))
    else:
        assert [m.arbitration_id for m in got] == [m.arbitration_id for m in msgs]


def test_malformed_candump_lines_are_counted_and_skipped(tmp_path) -> None:
    lines = RAV4_LOG.read_text().splitlines()[:50]
    lines[3] = "garbage"
    lines[10] = lines[10].replace("#", "#ZZ")
    lines[20] = "(12.3) can0"
    lines.insert(30, "")  # blank lines are not malformed
    lines.append("(1.0) can0 123#zz")
    path = tmp_path / "bad.log"
    path.write_text("\n".join(lines) + "\n")
    log = TolerantLog(path)
    got = list(log)
    assert len(got) == 50 - 3
    assert log.stats.malformed == 4
    assert len(log.stats.examples) == 4
    assert "ValueError" in log.stats.examples[0]


def test_csv_restart_replays_the_header(tmp_path, msgs) -> None:
    path = _write(tmp_path / "x.csv", msgs[:40])
    lines = path.read_text().splitlines()
    lines[5] = "nonsense"
    lines[6] = "1.0,zz,0,0,0,8,AAAA"
    path.write_text("\n".join(lines) + "\n")
    log = TolerantLog(path)
    got = list(log)
    assert log.stats.malformed == 2
    assert len(got) == 38  # no good line lost to the header skip of the restarted reader
    assert all(_same(a, b) for a, b in zip(got, msgs[:4] + msgs[6:40], strict=True))
    assert log.stats.examples[0].startswith("line 6:")


def test_truncated_binary_log_stops_cleanly(tmp_path, msgs) -> None:
    many = msgs * 40
    path = _write(tmp_path / "x.blf", many)
    data = path.read_bytes()
    cut = tmp_path / "cut.blf"
    cut.write_bytes(data[: len(data) // 2] + b"\x00garbage")
    log = TolerantLog(cut)
    got = list(log)
    assert 0 < len(got) < len(many)


def test_corrupt_gzip_is_reported_not_raised(tmp_path, msgs) -> None:
    _write(tmp_path / "x.log", msgs)
    z = gzip.compress((tmp_path / "x.log").read_bytes())
    path = tmp_path / "x.log.gz"
    path.write_bytes(z[: len(z) // 2])
    log = TolerantLog(path)
    got = list(log)
    assert 0 < len(got) < len(msgs)
    assert log.stats.truncated


def test_user_errors_are_one_line(tmp_path) -> None:
    with pytest.raises(LogError, match="no such file"):
        TolerantLog(tmp_path / "missing.log")
    with pytest.raises(LogError, match="is a directory"):
        TolerantLog(tmp_path)
    (tmp_path / "x.xyz").write_text("")
    with pytest.raises(LogError, match=r"unknown log format '\.xyz'"):
        TolerantLog(tmp_path / "x.xyz")


def test_progress_is_a_fraction(tmp_path, msgs) -> None:
    path = _write(tmp_path / "x.log", msgs * 50)
    log = TolerantLog(path)
    seen = []
    for i, _ in enumerate(log):
        if i % 3000 == 0:
            seen.append(log.progress())
    assert all(p is not None and 0 <= p <= 1 for p in seen)
    assert seen == sorted(seen)
