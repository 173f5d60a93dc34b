"""``canmass check`` and ``canmass replay`` on the example configs, as a user runs them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from canmass.cli import main

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "config" / "examples").glob("*.yaml"))
LOG = ROOT / "tests" / "data" / "real" / "rav4_seg40_bus0.candump.log"
RAV4 = ROOT / "config" / "examples" / "toyota_rav4.yaml"


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_check_passes_on_every_example(path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    if "opendbc:" in path.read_text():
        pytest.importorskip("opendbc")
    assert main(["check", "--config", str(path)]) == 0
    out = capsys.readouterr()
    text = out.out + out.err
    assert "OK with" in text
    assert "Traceback" not in text


def test_check_with_the_real_log_reports_rates_and_a_positive_accel_correlation(capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["check", "--config", str(RAV4), str(LOG)]) == 0
    text = capsys.readouterr().out
    assert "KINEMATICS.ACCEL_X" in text and "GEAR_PACKET.DRIVE_ENGAGED" in text
    corr = [ln for ln in text.splitlines() if "correlation" in ln]
    assert corr and "+0." in corr[0], corr


def test_replay_of_the_real_minute_prints_the_final_estimate(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "rav4.jsonl"
    assert main(["replay", "--quiet", "--config", str(RAV4), "--jsonl", str(out), str(LOG)]) == 0
    lines = [json.loads(s) for s in out.read_text().splitlines()]
    final = lines[-1]
    assert final.get("final") is True
    assert 1702 <= final["mass_kg"] <= 1882, final
    assert 0.01 < final["mass_std_kg"] / final["mass_kg"] < 0.2, final
    assert final["status"] in ("CONVERGING", "VALID")
    # one line per second of data, about 60 of them
    assert 55 <= len(lines) <= 65


def test_check_flags_the_accel_x_sign_when_scale_minus_1_is_missing(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    text = RAV4.read_text()
    assert "signal: ACCEL_X, scale: -1}" in text
    wrong = text.replace("signal: ACCEL_X, scale: -1}", "signal: ACCEL_X}").replace(
        "dbc: ../../dbc/", f"dbc: {ROOT / 'dbc'}/"
    )
    p = tmp_path / "rav4_wrong_sign.yaml"
    p.write_text(wrong)
    assert main(["check", "--config", str(p), str(LOG)]) == 0  # a warning, not an error
    out = capsys.readouterr()
    text = out.out + out.err
    corr = [ln for ln in text.splitlines() if "correlation" in ln]
    assert corr and "-0." in corr[0], corr
    assert "wrong sign" in text
