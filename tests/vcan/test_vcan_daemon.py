"""End-to-end: `canmass run` on a real vcan0 with canplayer, candump, cansend and `canmass listen`.

One daemon drives the convergence run (tests 1 and 6: a >= 180 s high-dynamics drive played in
real time, MassEstimate captured by candump and by `canmass listen`), is stopped with SIGTERM, and
a second daemon started from its state serves the restart, garbage and link tests (4, 3, 2), so
that the slow guest starts Python as rarely as possible. Tests run in file order.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import vcan_support as vs

pytestmark = pytest.mark.vcan

#: A canmass process in the TCG guest needs tens of seconds just to import numpy/scipy/cantools.
START_TIMEOUT_S = 300.0
PUBLISH_PERIOD_S = 1.0
LIVE = {"VALID", "CONVERGING", "LOAD_CHANGE"}


@dataclass
class Env:
    """The prepared test data."""

    dir: Path
    cfg: Path
    dbc: Path
    decoder: vs.MassDecoder
    mass_min_kg: float
    mass_max_kg: float
    out_id: int

    def drive(self, d: vs.Drive) -> tuple[Path, dict[str, Any], list[dict[str, Any]]]:
        log, truth, replay = vs.drive_files(self.dir, d)
        return log, json.loads(truth.read_text()), vs.read_jsonl(replay)


@dataclass
class DriveRun:
    """What the convergence run left behind."""

    work: Path
    state: Path
    dump: str
    listen_out: str
    daemon_rc: int
    daemon_err: str
    jsonl: list[dict[str, Any]]
    play_start: float
    play_end: float
    stop_t: float
    frames: list[dict[str, Any]] = field(default_factory=list)


def daemon_cmd(env: Env, state: Path, jsonl: Path, interval: float = 10.0) -> list[str]:
    return [
        *vs.canmass_cmd(),
        "run",
        "--config",
        str(env.cfg),
        "--state",
        str(state),
        "--jsonl",
        str(jsonl),
        "--state-interval",
        f"{interval:g}",
        "-i",
        "socketcan",
        "-c",
        vs.CHANNEL,
    ]


def candump_cmd(env: Env) -> list[str]:
    """candump -L of the MassEstimate id only (the kernel filters the drive's inputs out)."""
    return ["candump", "-L", f"{vs.CHANNEL},{env.out_id:03X}:7FF"]


def play(log: Path, timeout: float) -> tuple[float, float]:
    """canplayer the log onto vcan0 in real time; (wall start, wall end)."""
    t0 = time.time()
    res = subprocess.run(
        ["canplayer", "-I", str(log), f"{vs.CHANNEL}=can0"],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    t1 = time.time()
    assert res.returncode == 0, f"canplayer failed ({res.returncode}): {res.stderr[-2000:]}"
    return t0, t1


def ip_link(state: str) -> None:
    subprocess.run(["ip", "link", "set", state, vs.CHANNEL], check=True)


@pytest.fixture(scope="module")
def env(tmp_path_factory: pytest.TempPathFactory) -> Env:
    """Vehicle, drives and replays: from CANMASS_VCAN_CACHE (prepared natively) or made here."""
    vs.need_tools("candump", "cansend", "canplayer", "ip")
    cache = os.environ.get("CANMASS_VCAN_CACHE")
    d = Path(cache) if cache else tmp_path_factory.mktemp("vcan-data")
    cfg = vs.prepare(d)  # a no-op when the cache is complete
    from canmass.config import load_config

    c = load_config(str(cfg))
    decoder = vs.MassDecoder(d / "car.dbc", c.output.message)
    return Env(
        d,
        cfg,
        d / "car.dbc",
        decoder,
        c.vehicle.mass_min_kg,
        c.vehicle.mass_max_kg,
        decoder.msg.frame_id,
    )


@pytest.fixture(scope="module")
def drive_run(env: Env, tmp_path_factory: pytest.TempPathFactory) -> DriveRun:
    """Daemon + candump + listen on vcan0, the convergence drive played, then SIGTERM."""
    work = tmp_path_factory.mktemp("drive")
    state, jsonl = work / "state.json", work / "daemon.jsonl"
    log, _, _ = env.drive(vs.CONVERGE)
    with vs.processes() as procs:
        dump = vs.Proc("candump", candump_cmd(env), work)
        procs.append(dump)
        listen = vs.Proc(
            "listen",
            [
                *vs.canmass_cmd(),
                "listen",
                "--config",
                str(env.cfg),
                "--json",
                "-i",
                "socketcan",
                "-c",
                vs.CHANNEL,
            ],
            work,
        )
        procs.append(listen)
        daemon = vs.Proc("daemon", daemon_cmd(env, state, jsonl), work)
        procs.append(daemon)

        def up() -> bool:
            assert daemon.alive(), daemon.describe()
            assert listen.alive(), listen.describe()
            return bool(vs.read_jsonl(jsonl)) and bool(listen.out().strip())

        vs.wait_for(up, START_TIMEOUT_S, "canmass run and canmass listen to come up")
        t0, t1 = play(log, vs.CONVERGE.duration_s * 1.5 + 60)
        time.sleep(2.5 * PUBLISH_PERIOD_S)
        assert daemon.alive(), daemon.describe()
        stop_t = time.time()
        rc = daemon.stop(signal.SIGTERM, 120)
        time.sleep(1.5)  # let listen and candump see the last frames
        listen.stop(signal.SIGTERM, 60)
        dump.stop(signal.SIGINT, 30)
        run = DriveRun(
            work,
            state,
            dump.out(),
            listen.out(),
            rc,
            daemon.err(),
            vs.read_jsonl(jsonl),
            t0,
            t1,
            stop_t,
        )
    run.frames = env.decoder.frames(run.dump)
    return run


# --------------------------------------------------------------------------- 1, 6, 4 (first part)


def test_convergence_on_vcan0_matches_truth_and_replay(env: Env, drive_run: DriveRun) -> None:
    """1: the last MassEstimate while the drive played is VALID, within 1 % of truth and 0.3 %
    of `canmass replay` on the same log."""
    _, truth, replay = env.drive(vs.CONVERGE)
    frames = drive_run.frames
    assert frames, (
        f"candump captured no MassEstimate frame; daemon:\n{drive_run.daemon_err[-2000:]}"
    )
    during = [f for f in frames if drive_run.play_start <= f["t"] <= drive_run.play_end]
    assert len(during) >= 0.9 * vs.CONVERGE.duration_s / PUBLISH_PERIOD_S, (
        f"only {len(during)} MassEstimate frames during a {vs.CONVERGE.duration_s:.0f} s drive"
    )
    log, _, _ = vs.drive_files(env.dir, vs.CONVERGE)
    n_log = sum(1 for line in log.open() if line.startswith("("))
    rx = max(r["rx_frames"] for r in drive_run.jsonl)
    print(f"daemon received {rx} of {n_log} frames played ({rx / n_log:.2%})")
    # a guest too slow for the played rate would make the comparison meaningless: say so
    assert rx >= 0.97 * n_log, f"daemon received only {rx} of {n_log} frames (guest too slow?)"
    last = during[-1]
    true_kg = float(truth["mass_kg"])
    err = last["Mass"] / true_kg - 1
    final = replay[-1]
    assert final.get("final"), "replay output has no final line"
    rel = last["Mass"] / final["mass_kg"] - 1
    summary = (
        f"daemon last frame {last['Mass']:.1f} kg ({last['Status']}), truth {true_kg:.0f} kg "
        f"({err:+.2%}), replay {final['mass_kg']:.1f} kg {final['status']} ({rel:+.2%})"
    )
    print(summary)
    assert last["Status"] == "VALID", summary
    assert abs(err) <= 0.01, summary
    assert abs(rel) <= 0.003, summary


def test_listen_prints_the_frames_the_daemon_sends(env: Env, drive_run: DriveRun) -> None:
    """6: `canmass listen --json` shows the same MassEstimate frames as candump."""
    listened = [json.loads(line) for line in drive_run.listen_out.splitlines() if line.strip()]
    assert len(listened) >= 0.9 * vs.CONVERGE.duration_s / PUBLISH_PERIOD_S, (
        f"listen printed {len(listened)} frames during a {vs.CONVERGE.duration_s:.0f} s drive"
    )
    # listen may have come up after the daemon's first frames: compare from its first frame on
    # (both timestamps are the kernel's receive time of the same frame on two sockets)
    first_t = listened[0]["t"]
    dumped = [f for f in drive_run.frames if f["t"] >= first_t - 0.05]
    seen = [(r["counter"], r["status"], round(r["mass_kg"], 1)) for r in listened]
    sent = [(f["Counter"], f["Status"], round(f["Mass"], 1)) for f in dumped]
    diff = next((i for i, (a, b) in enumerate(zip(seen, sent, strict=False)) if a != b), None)
    assert seen == sent, f"listen: {len(seen)} frames, candump: {len(sent)}; first diff at {diff}"


def test_sigterm_exits_0_and_saves_state(drive_run: DriveRun) -> None:
    """4a: SIGTERM → exit 0 and, saved at that moment, a state holding the published estimate."""
    assert drive_run.daemon_rc == 0, drive_run.daemon_err[-2000:]
    doc = json.loads(drive_run.state.read_text())
    assert doc["kind"] == "canmass-state"
    assert doc["saved_at"] >= drive_run.stop_t - 1.0, "state not saved at SIGTERM"
    last = doc["last_estimate"]
    assert last is not None, doc
    on_bus = drive_run.frames[-1]
    assert abs(last["mass_kg"] - on_bus["Mass"]) <= 1.0, (last, on_bus)


# --------------------------------------------------------------------------- the restarted daemon


@dataclass
class Restarted:
    """The second daemon, started from the first one's state; shared by tests 4b, 3 and 2."""

    env: Env
    work: Path
    daemon: vs.Proc
    dump: vs.Proc
    jsonl: Path
    started: float
    truth_kg: float

    def frames(self) -> list[dict[str, Any]]:
        return self.env.decoder.frames(self.dump.out())

    def records(self) -> list[dict[str, Any]]:
        return vs.read_jsonl(self.jsonl)


@pytest.fixture(scope="module")
def restarted(env: Env, drive_run: DriveRun, tmp_path_factory: pytest.TempPathFactory):
    """Start `canmass run` again with the saved state; stop it (SIGTERM) after the last test."""
    work = tmp_path_factory.mktemp("restart")
    state = work / "state.json"
    state.write_bytes(drive_run.state.read_bytes())
    jsonl = work / "daemon.jsonl"
    _, truth, _ = env.drive(vs.CONVERGE)
    with vs.processes() as procs:
        dump = vs.Proc("candump", candump_cmd(env), work)
        procs.append(dump)
        time.sleep(0.5)
        t0 = time.time()
        daemon = vs.Proc("daemon", daemon_cmd(env, state, jsonl), work)
        procs.append(daemon)
        r = Restarted(env, work, daemon, dump, jsonl, t0, float(truth["mass_kg"]))

        def first() -> bool:
            assert daemon.alive(), daemon.describe()
            return bool(r.frames())

        vs.wait_for(first, START_TIMEOUT_S, "the restarted daemon's first MassEstimate")
        yield r
        rc = daemon.stop(signal.SIGTERM, 120)
        assert rc == 0, daemon.describe()


def test_restart_publishes_valid_mass_in_first_frame(
    restarted: Restarted, drive_run: DriveRun
) -> None:
    """4b: after a restart from the saved state the very first frame is VALID within 1 %."""
    first = restarted.frames()[0]
    saved = json.loads(drive_run.state.read_text())["last_estimate"]
    assert abs(first["Mass"] - saved["mass_kg"]) <= 1.0, ("not the saved estimate", first, saved)
    err = first["Mass"] / restarted.truth_kg - 1
    assert first["Status"] == "VALID", first
    assert abs(err) <= 0.01, (
        f"first frame {first['Mass']:.1f} kg vs {restarted.truth_kg} ({err:+.2%})"
    )


GARBAGE = (
    # short DLC on configured ids
    "0C0#0102",
    "130#01",
    "1A0#",
    "0D0#",
    # out-of-range values (VehicleSpeed 655 km/h, LongAccel 32.8 m/s^2, torque 3277 Nm, wheels)
    "130#FFFFFF7F00000000",
    "0C0#FF7FFF7F00000000",
    "1A0#FFFFFFFFFFFFFFFF",
    # unknown ids
    "123#0011223344556677",
    "7FF#FFFFFFFFFFFFFFFF",
    # extended ids with the configured numbers
    "000000C0#FF7F000000000000",
    "00000130#FFFF000000000000",
    # remote frames
    "0C0#R",
    "130#R8",
    "1B0#R",
)


def test_garbage_frames_are_survived(restarted: Restarted) -> None:
    """3: cansend garbage on configured and unknown ids while a drive plays: the daemon keeps
    running, every published mass stays in the vehicle's range and within 3 % of truth."""
    env = restarted.env
    log, _, _ = env.drive(vs.SHORT)
    n_before = len(restarted.frames())
    player = subprocess.Popen(["canplayer", "-I", str(log), f"{vs.CHANNEL}=can0"])
    sent = 0
    try:
        t_end = time.monotonic() + vs.SHORT.duration_s - 5
        while time.monotonic() < t_end:
            for frame in GARBAGE:
                subprocess.run(["cansend", vs.CHANNEL, frame], check=True, timeout=30)
                sent += 1
            assert restarted.daemon.alive(), restarted.daemon.describe()
            time.sleep(1.0)
        assert player.wait(vs.SHORT.duration_s + 120) == 0
    finally:
        if player.poll() is None:
            player.kill()
    time.sleep(2 * PUBLISH_PERIOD_S)
    assert restarted.daemon.alive(), restarted.daemon.describe()
    frames = restarted.frames()[n_before:]
    assert len(frames) >= 0.8 * vs.SHORT.duration_s / PUBLISH_PERIOD_S, (
        f"{len(frames)} frames in {vs.SHORT.duration_s:.0f} s"
    )
    bad = [
        f
        for f in frames
        if not (env.mass_min_kg <= f["Mass"] <= env.mass_max_kg)
        or abs(f["Mass"] / restarted.truth_kg - 1) > 0.03
        or f["Status"] == "FAULT"
    ]
    assert not bad, f"{len(bad)} implausible frames after {sent} garbage frames, e.g. {bad[:3]}"
    print(
        f"{sent} garbage frames sent; masses {min(f['Mass'] for f in frames):.1f}.."
        f"{max(f['Mass'] for f in frames):.1f} kg"
    )


def test_link_down_and_up(restarted: Restarted, tmp_path: Path) -> None:
    """2: vcan0 goes down while a drive plays: FAULT/STALE while down, the daemon does not exit,
    and it resumes when the link is up again."""
    env = restarted.env
    log, _, _ = env.drive(vs.SHORT)
    part1, part2 = tmp_path / "part1.log", tmp_path / "part2.log"
    assert vs.log_slice(log, part1, 0, 20) > 0
    assert vs.log_slice(log, part2, 20, 40) > 0
    player = subprocess.Popen(
        ["canplayer", "-I", str(part1), f"{vs.CHANNEL}=can0"], stderr=subprocess.DEVNULL
    )
    try:
        time.sleep(10)
        assert player.poll() is None, "canplayer ended before the link went down"
        down_t = time.time()
        ip_link("down")  # canplayer gets ENETDOWN and stops: the drive is cut off
        try:
            time.sleep(8)
            assert restarted.daemon.alive(), restarted.daemon.describe()
        finally:
            ip_link("up")
        up_t = time.time()
    finally:
        if player.poll() is None:
            player.kill()
        player.wait(30)
    dump2 = vs.Proc("candump2", candump_cmd(env), tmp_path)  # the first candump may have died
    try:
        time.sleep(0.5)
        play(part2, 120)
        time.sleep(2.5 * PUBLISH_PERIOD_S)
        assert restarted.daemon.alive(), restarted.daemon.describe()
    finally:
        dump2.stop(signal.SIGINT, 30)
    recs = restarted.records()
    while_down = [r for r in recs if down_t + 1.5 <= r["wall"] <= up_t]
    assert while_down, "no jsonl record while the link was down"
    healthy = [r for r in while_down if r["status"] not in ("FAULT", "STALE")]
    assert not healthy, f"published as healthy while down: {healthy[:3]}"
    assert any(r["status"] == "FAULT" for r in while_down), (
        f"ENETDOWN not reported as FAULT: {[r['status'] for r in while_down]}"
    )
    after = [r for r in recs if r["wall"] > up_t + 2]
    assert after and after[-1]["rx_frames"] > while_down[-1]["rx_frames"], "no input after up"
    assert any(r["status"] in LIVE and r["sent"] for r in after), (
        f"did not resume: {[r['status'] for r in after]}"
    )
    frames2 = env.decoder.frames(dump2.out())
    assert frames2, "no MassEstimate on the bus after the link came back"
    assert any(f["Status"] in LIVE for f in frames2), [f["Status"] for f in frames2]


def test_garbage_was_counted(restarted: Restarted) -> None:
    """3b: the garbage reached the core and was rejected by kind (daemon exit log counters)."""
    restarted.daemon.stop(signal.SIGTERM, 120)
    err = restarted.daemon.err()
    counts = {k: int(v) for k, v in re.findall(r"'(\w+)': (\d+)", err.split("core {")[-1])}
    assert counts.get("short_dlc", 0) > 0 and counts.get("remote", 0) > 0, err[-2000:]
    assert counts.get("out_of_range", 0) > 0, err[-2000:]
