"""SIGKILL `canmass run` at random moments and in the middle of state saves (issue 6, test 5).

Real daemon processes, killed for real, >= 20 times in a row on the same state file: after every
kill the file parses as a complete canmass state, and the next start succeeds and restores it.
Half the kills land at a random instant, half the instant a temporary state file appears (i.e.
during a save: between the tmp file's creation and its rename). This needs no CAN traffic, so it
runs natively with python-can's ``virtual`` interface (in the TCG guest every start of Python costs
tens of seconds; the vcan tests cover the bus side).
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from canmass.shell import state as state_io
from canmass.shell.vehicle import open_pipeline

KILLS = 20
START_TIMEOUT_S = 60.0
SIM_ARGS = ("--mass", "2038", "--profile", "high", "--duration", "120", "--seed", "3")

pytestmark = pytest.mark.slow


def canmass_cmd() -> list[str]:
    script = Path(sys.executable).parent / "canmass"
    return [str(script)] if script.exists() else [sys.executable, "-m", "canmass"]


def make_prior(tmp_path: Path) -> dict:
    """A state file from a real (short) simulated drive through the core; returns its JSON."""
    log = tmp_path / "drive.log"
    subprocess.run(
        [*canmass_cmd(), "simulate", *SIM_ARGS, "--out", str(log)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    _, pipe = open_pipeline(None)
    out = []
    batch: list[can.Message] = []
    for msg in can.LogReader(str(log)):
        batch.append(msg)
        if len(batch) == 256:
            out += pipe.feed(batch)
            batch = []
    out += pipe.feed(batch)
    out += pipe.finish()
    assert out and out[-1].updates > 0, "the prior drive produced no estimator update"
    path = tmp_path / "state.json"
    state_io.save_state(path, pipe.state_dict(), out[-1])
    return json.loads(path.read_text())


def first_record(jsonl: Path, proc: subprocess.Popen, err: Path) -> dict:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"canmass run exited {proc.returncode}:\n{err.read_text()}"
        if jsonl.exists():
            lines = jsonl.read_text().splitlines()
            if lines and lines[0].endswith("}"):
                return json.loads(lines[0])
        time.sleep(0.01)
    proc.kill()
    raise AssertionError(f"no published estimate within {START_TIMEOUT_S} s:\n{err.read_text()}")


def tmp_files(d: Path, name: str) -> list[str]:
    return [n for n in os.listdir(d) if n.startswith(f".{name}.tmp.")]


def test_sigkill_during_saves_never_corrupts_state(tmp_path: Path) -> None:
    prior = make_prior(tmp_path)
    prior_updates = prior["last_estimate"]["updates"]
    state = tmp_path / "state.json"
    rng = random.Random(20261214)
    mid_save = 0
    run_args = ["--state-interval", "0.02", "-i", "virtual", "-c", f"sigkill{os.getpid()}"]
    for i in range(KILLS + 1):
        jsonl, err = tmp_path / f"run{i}.jsonl", tmp_path / f"run{i}.err"
        with err.open("wb") as ferr:
            proc = subprocess.Popen(
                [*canmass_cmd(), "run", "--state", str(state), "--jsonl", str(jsonl), *run_args],
                stdout=subprocess.DEVNULL,
                stderr=ferr,
                stdin=subprocess.DEVNULL,
            )
            try:
                # the next start succeeds and has the prior: its first estimate carries it
                rec = first_record(jsonl, proc, err)
                assert rec["updates"] == prior_updates, (i, rec, err.read_text()[-2000:])
                if i == KILLS:  # the last one is stopped properly
                    proc.send_signal(signal.SIGTERM)
                    assert proc.wait(60) == 0, err.read_text()
                    break
                if i % 2:
                    time.sleep(rng.uniform(0.0, 0.3))
                else:  # wait for a save in progress: its tmp file exists until the rename
                    deadline = time.monotonic() + 10
                    while not tmp_files(tmp_path, state.name) and time.monotonic() < deadline:
                        pass
                proc.send_signal(signal.SIGKILL)
                proc.wait(30)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait(30)
        if tmp_files(tmp_path, state.name):
            mid_save += 1
        res = state_io.load_state(state)
        assert res.problem is None, f"kill {i + 1}: state unreadable: {res.problem}"
        doc = json.loads(state.read_text())  # strictly parseable, as a consumer would read it
        assert doc["last_estimate"]["updates"] == prior_updates
    print(f"{KILLS} SIGKILLs, {mid_save} of them inside a save (tmp file left behind)")
    assert mid_save >= 1, "no kill landed inside a save: the test did not test what it claims"
    assert not tmp_files(tmp_path, state.name), "tmp files left after a clean start and stop"
