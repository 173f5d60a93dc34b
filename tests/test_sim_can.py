"""Simulator CAN side: DBC-exact encoding, cycle times, reproducibility, truth file, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from canmass.cli import main
from canmass.config import load_config
from canmass.dbc import load_dbc
from canmass.sim import mass_at, parse_load_change, resolve_load_changes, simulate, write_frames
from canmass.sim.canlog import MessageEncoder, physical_to_raw

ROOT = Path(__file__).resolve().parents[1]
DBCS = [ROOT / "dbc" / "canmass.dbc", ROOT / "dbc" / "toyota_new_mc_pt_generated.dbc"]


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.mark.parametrize("path", DBCS, ids=lambda p: p.stem)
def test_vectorised_encoding_equals_cantools(path: Path) -> None:
    db = load_dbc(path).db
    rng = np.random.default_rng(1)
    checked = 0
    for msg in db.messages:
        enc = MessageEncoder(msg)
        if not enc.fast or msg.length > 8:
            continue
        n = 20
        raw = {}
        for s in msg.signals:
            lo, hi = (
                (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1)
                if s.is_signed
                else (
                    0,
                    (1 << s.length) - 1,
                )
            )
            raw[s.name] = rng.integers(lo, hi, endpoint=True, size=n)
        ours = enc.encode(raw, n)
        for k in range(n):
            try:
                ref = msg.encode(
                    {s: int(v[k]) for s, v in raw.items()},
                    scaling=False,
                    strict=False,
                    padding=False,
                )
            except OverflowError:  # a signal the DBC places beyond the frame: cantools refuses
                break
            assert bytes(ours[k]) == ref, (msg.name, k)
            checked += 1
    assert checked >= 5 * 20


def test_quantisation_like_cantools() -> None:
    db = cantools.database.load_file(str(DBCS[0]))
    msg = db.get_message_by_name("VehicleDynamics")
    sig = msg.get_signal_by_name("LongAccel")
    vals = np.array([-0.0004, 0.0005, 0.0015, 1.23456, -3.2105, 25.0, -25.0])
    raw = physical_to_raw(sig, vals)
    for v, r in zip(vals, raw, strict=True):
        clipped = min(max(v, sig.minimum), sig.maximum)
        data = msg.encode(
            {
                "VehicleSpeed": 0,
                "LongAccel": clipped,
                "LatAccel": 0,
                "YawRate": 0,
                "DynamicsCounter": 0,
            }
        )
        assert msg.decode(data)["LongAccel"] == pytest.approx(r * sig.scale)


def test_cycle_times_match_the_dbc(cfg) -> None:
    db = load_dbc(cfg.dbc).db
    res = simulate(cfg, mass_kg=2038, profile="low", duration_s=30, seed=1)
    ids = res.frames.arbitration_id
    ts = res.frames.timestamp
    sent = set()
    for msg in db.messages:
        sel = ids == msg.frame_id
        if not sel.any():
            continue
        sent.add(msg.name)
        dt = np.diff(ts[sel])
        period = msg.cycle_time / 1000.0
        assert np.median(dt) == pytest.approx(period, rel=0.02), msg.name
        assert dt.min() > 0.5 * period  # jitter never reorders a message's own frames
        expected = 30.0 / period
        assert 0.98 * expected <= sel.sum() <= expected + 1  # lost frames are rare
        assert res.truth["message_periods_s"][msg.name] == pytest.approx(period)
    assert sent == {"EngineTorque", "Gearbox", "VehicleDynamics", "WheelSpeeds", "Brake", "Ambient"}
    assert np.all(np.diff(ts) >= 0)
    # the alive counter counts
    dyn = [f for f in res.frames if f.arbitration_id == 0x130][:20]
    counters = [db.decode_message(0x130, f.data)["DynamicsCounter"] for f in dyn]
    assert counters == [k % 16 for k in range(20)]


def test_seed_reproducible_and_different(cfg) -> None:
    a = simulate(cfg, mass_kg=2038, profile="high", duration_s=20, seed=7)
    b = simulate(cfg, mass_kg=2038, profile="high", duration_s=20, seed=7)
    c = simulate(cfg, mass_kg=2038, profile="high", duration_s=20, seed=8)
    assert a.frames.data == b.frames.data
    assert np.array_equal(a.frames.timestamp, b.frames.timestamp)
    assert a.truth == b.truth
    assert a.frames.data != c.frames.data


def test_truth_matches_mass_and_load_changes(cfg, tmp_path: Path) -> None:
    changes = resolve_load_changes(
        2038, [parse_load_change("40:+300"), parse_load_change("70:2100")]
    )
    assert changes == [(40.0, 2338.0), (70.0, 2100.0)]
    res = simulate(cfg, mass_kg=2038, profile="low", duration_s=90, seed=2, load_changes=changes)
    t = res.truth
    assert t["mass_kg"] == 2038
    assert [s["mass_kg"] for s in t["mass_segments"]] == [2038, 2338, 2100]
    assert t["load_changes"][0] == {"t_s": 40.0, "mass_kg": 2338.0, "delta_kg": 300.0}
    assert mass_at(t, 39.9) == 2038 and mass_at(t, 40.0) == 2338 and mass_at(t, 89) == 2100
    d = res.drive
    assert np.all(d.mass[d.t < 40] == 2038) and np.all(d.mass[(d.t >= 40) & (d.t < 70)] == 2338)
    # the driver stops for the load change
    assert d.v[int(40.0 / 1e-3)] == 0.0
    assert 0.010 <= t["f_r"] <= 0.013 and 0.29 <= t["c_x"] <= 0.35
    for bad in ("40", "x:1", "-1:+3", "5:abc"):
        with pytest.raises(ValueError):
            parse_load_change(bad)


def test_log_round_trip_candump_and_asc(cfg, tmp_path: Path) -> None:
    res = simulate(cfg, mass_kg=2038, profile="urban", duration_s=5, seed=3)
    for name in ("x.log", "x.asc"):
        p = tmp_path / name
        write_frames(res.frames, p)
        back = list(can.LogReader(str(p)))
        assert len(back) == len(res.frames)
        # .asc stores times relative to its first frame
        base = float(res.frames.timestamp[0]) - back[0].timestamp
        for m, f in zip(back[:500], res.frames, strict=False):
            assert m.arbitration_id == f.arbitration_id
            assert bytes(m.data) == f.data
            assert m.timestamp + base == pytest.approx(f.timestamp, abs=2e-6)
    first = (tmp_path / "x.log").read_text().splitlines()[0]
    assert first.startswith("(1700000000.") and " can0 " in first and "#" in first


def test_cli_simulate(tmp_path: Path, capsys) -> None:
    log, truth = tmp_path / "d.log", tmp_path / "d.json"
    rc = main(
        [
            "simulate",
            "--mass",
            "2340",
            "--profile",
            "high",
            "--duration",
            "10",
            "--seed",
            "4",
            "--out",
            str(log),
            "--truth",
            str(truth),
            "--load-change",
            "5:+100",
            "--noise",
            "2",
        ]
    )
    assert rc == 0
    t = json.loads(truth.read_text())
    assert t["mass_kg"] == 2340 and t["noise_scale"] == 2 and t["profile"] == "high"
    assert t["load_changes"][0]["mass_kg"] == 2440
    assert t["frames"] == len(log.read_text().splitlines())
    capsys.readouterr()
    for argv, needle in [
        (["--mass", "0"], "--mass"),
        (["--mass", "2000", "--load-change", "abc"], "--load-change"),
        (["--mass", "2000", "--config", str(tmp_path / "none.yaml")], "none.yaml"),
    ]:
        rc = main(["simulate", "--duration", "1", "--out", str(tmp_path / "e.log"), *argv])
        err = capsys.readouterr().err
        assert rc == 2 and needle in err and "Traceback" not in err
    rc = main(["simulate", "--mass", "2000", "--duration", "1", "--out", str(tmp_path / "e.xyz")])
    assert rc == 2 and "xyz" in capsys.readouterr().err


def test_roles_sharing_a_signal_are_warned_about(tmp_path: Path) -> None:
    import yaml

    from canmass.sim.scenario import shared_signal_warnings

    doc = yaml.safe_load((ROOT / "config" / "canmass.yaml").read_text())
    doc["dbc"] = str(ROOT / "dbc" / "canmass.dbc")
    doc["signals"]["vehicle_speed"] = {"message": "WheelSpeeds", "signal": "WheelSpeedRL"}
    p = tmp_path / "shared.yaml"
    p.write_text(yaml.safe_dump(doc))
    warnings = shared_signal_warnings(load_config(p))
    assert len(warnings) == 1 and "vehicle_speed" in warnings[0] and "wheel_speed_rl" in warnings[0]
    assert shared_signal_warnings(load_config()) == []


def test_torque_offset_shifts_the_torque_signals_while_a_gear_is_engaged(cfg) -> None:
    """``torque_offset_nm`` (the sensitivity study's ECU torque error) moves the decoded clutch
    and engine torque by the offset, to the DBC's resolution, in every frame sent with a gear in,
    and leaves frames with the clutch open and all other messages as they were."""
    db = load_dbc(cfg.dbc).db
    kw = {"mass_kg": 2038, "profile": "urban", "duration_s": 60, "seed": 4}
    base = simulate(cfg, **kw)
    off = simulate(cfg, **kw, torque_offset_nm=7.0)
    assert off.truth["torque_offset_nm"] == 7.0 and base.truth["torque_offset_nm"] == 0.0
    assert np.array_equal(base.frames.timestamp, off.frames.timestamp)
    msg = db.get_message_by_name("EngineTorque")
    gear = base.drive.gear
    seen = {True: 0, False: 0}
    for f0, f1 in zip(base.frames, off.frames, strict=True):
        if f0.arbitration_id != msg.frame_id:
            assert f0.data == f1.data
            continue
        # the frame samples the drive a few ms before its timestamp: away from a gear change
        k = int((f0.timestamp - base.truth["t0"]) / 1e-3)
        near = gear[max(0, k - 50) : k + 1]
        if len(near) == 0 or near.min() != near.max():
            continue
        a, b = db.decode_message(msg.frame_id, f0.data), db.decode_message(msg.frame_id, f1.data)
        engaged = bool(near[0] != 0)
        for sig in ("ClutchTorque", "EngineTorque"):
            step = msg.get_signal_by_name(sig).scale
            assert b[sig] - a[sig] == pytest.approx(7.0 if engaged else 0.0, abs=step), sig
        seen[engaged] += 1
    assert seen[True] > 1000 and seen[False] > 50
