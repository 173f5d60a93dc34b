"""State files: round trip, every way a file can be bad, and SIGKILL during a save (for real)."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from canmass.core.types import Estimate, Status
from canmass.shell.state import load_state, remove_stale_tmp, save_state
from daemon_fakes import FakePipeline, make_rigs

EST = Estimate(12.5, 2038.5, 9.75, Status.VALID, 17)


@pytest.fixture
def rig(tmp_path: Path):
    yield from make_rigs(tmp_path)


def test_round_trip(tmp_path: Path) -> None:
    p = tmp_path / "s.json"
    save_state(p, {"a": [1, 2.5], "b": {"c": None}}, EST, meta={"x": 1}, saved_at=99.0)
    res = load_state(p)
    assert res.problem is None
    assert res.pipeline == {"a": [1, 2.5], "b": {"c": None}}
    assert res.last_estimate == EST and res.saved_at == 99.0
    assert [x.name for x in tmp_path.iterdir()] == ["s.json"]  # no temporary left behind
    assert (p.stat().st_mode & 0o777) == 0o600


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (b"", "not JSON"),
        (b'{"kind": "canmass-state", "version": 1, "pipe', "not JSON"),
        (b"\xff\xfe garbage", "not JSON"),
        (b"[1, 2]", "not a canmass state file"),
        (b'{"kind": "something else"}', "not a canmass state file"),
        (b'{"kind": "canmass-state", "version": 99, "pipeline": {}}', "version 99"),
        (b'{"kind": "canmass-state", "version": 1, "pipeline": 3}', "no pipeline state"),
        (
            b'{"kind": "canmass-state", "version": 1, "pipeline": {}, "last_estimate": {"t": 1}}',
            "corrupt last_estimate",
        ),
    ],
)
def test_bad_files_are_reported_not_raised(tmp_path: Path, content: bytes, problem: str) -> None:
    p = tmp_path / "s.json"
    p.write_bytes(content)
    res = load_state(p)
    assert res.pipeline is None and res.problem is not None and problem in res.problem


def test_missing_and_unreadable(tmp_path: Path) -> None:
    assert load_state(tmp_path / "nope.json").problem == "no state file yet"
    assert "cannot read" in (load_state(tmp_path).problem or "")  # a directory


def test_nan_is_refused_at_save_so_the_file_stays_strict_json(tmp_path: Path) -> None:
    p = tmp_path / "s.json"
    save_state(p, {"ok": 1}, EST)
    with pytest.raises(ValueError):
        save_state(p, {"bad": float("nan")}, EST)
    assert load_state(p).pipeline == {"ok": 1}  # the old file is untouched
    assert remove_stale_tmp(p) == 0


def test_daemon_ignores_corrupt_and_incompatible_state(rig, tmp_path: Path, caplog) -> None:
    p = tmp_path / "state.json"
    p.write_bytes(b"{ truncated")
    r = rig()
    assert r.daemon.restore_state() is False
    assert "corrupt" in caplog.text
    save_state(p, {"from": "another estimator"}, EST)
    r2 = rig()
    assert r2.daemon.restore_state() is False
    assert "incompatible" in caplog.text
    r2.start()
    r2.run(2.0, frames=True)  # and it runs normally, then overwrites with a good state
    r2.close()
    assert load_state(p).pipeline == r2.pipeline.state_dict()


def test_daemon_save_failure_is_counted_not_fatal(rig, tmp_path: Path) -> None:
    r = rig()
    r.daemon.opts.state_path = tmp_path / "no-such-dir" / "state.json"
    assert r.daemon.save_state() is False
    assert r.daemon.counters["state_errors"] == 1


def test_restart_publishes_the_restored_status_at_once(rig) -> None:
    r = rig()
    r.start()
    r.run(3.0, frames=True)
    assert r.published()[-1]["status"] == "VALID"
    r.close()

    class Restoring(FakePipeline):
        """Like the real pipeline must: after load_state the prior's status, before frames."""

        def load_state(self, d: dict) -> None:
            super().load_state(d)
            self.restored = True

        def poll(self, now: float) -> Estimate:
            est = super().poll(now)
            if getattr(self, "restored", False) and self.last_ts is None:
                return Estimate(now, self.mass, 10.0, Status.VALID, self.n // 10)
            return est

    r2 = rig(pipeline=Restoring())
    r2.start()
    r2.run(0.01)
    first = r2.published()
    assert len(first) == 1 and first[0]["status"] == "VALID"
    assert first[0]["mass_kg"] == pytest.approx(r.pipeline.mass, abs=0.5)
    r2.run(2.0)  # but no input frame arrives: after the input timeout it is not fresh any more
    assert [f["status"] for f in r2.published()] == ["STALE", "STALE"]


def test_stale_temporaries_are_removed_on_restore(rig, tmp_path: Path) -> None:
    (tmp_path / ".state.json.tmp.12345").write_bytes(b"half")
    r = rig()
    r.daemon.restore_state()
    assert not (tmp_path / ".state.json.tmp.12345").exists()


WRITER = r"""
import sys
from canmass.shell.state import save_state
path = sys.argv[1]
payload = ["x" * 1000] * 2000    # ~2 MB per save: a kill lands inside the write most of the time
gen = int(sys.argv[2])
print("started", flush=True)
while True:
    gen += 1
    save_state(path, {"gen": gen, "payload": payload}, None)
"""


def test_sigkill_during_save_leaves_old_or_new_state(tmp_path: Path) -> None:
    p = tmp_path / "state.json"
    save_state(p, {"gen": 0, "payload": []}, None)
    rnd = random.Random(5)
    prev = 0
    mid_write = 0
    for i in range(1, 25):
        base = i * 1_000_000  # the child saves base+1, base+2, ...
        proc = subprocess.Popen(
            [sys.executable, "-c", WRITER, str(p), str(base)],
            stdout=subprocess.PIPE,
            env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"},
        )
        assert proc.stdout is not None
        assert proc.stdout.readline() == b"started\n"
        time.sleep(rnd.uniform(0.0, 0.08))
        proc.send_signal(signal.SIGKILL)
        assert proc.wait() == -signal.SIGKILL
        mid_write += remove_stale_tmp(p)  # a temporary left over = killed inside a save
        res = load_state(p)
        assert res.problem is None, res.problem
        gen = res.pipeline["gen"]
        assert gen == prev or gen > base  # the old state, or one of the new complete ones
        assert len(res.pipeline["payload"]) == (0 if gen == 0 else 2000)
        prev = gen
    print(f"{mid_write} of 24 kills landed inside a save")
    assert mid_write >= 1  # the kills did land inside saves
