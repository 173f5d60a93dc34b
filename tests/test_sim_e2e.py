"""End to end: ``canmass simulate`` writes a log, ``canmass replay`` estimates its mass."""

from __future__ import annotations

import json
from pathlib import Path

from canmass.cli import main


def _replay_final(tmp_path: Path, *sim_args: str) -> tuple[dict, dict]:
    log, truth, out = tmp_path / "d.log", tmp_path / "d.json", tmp_path / "est.jsonl"
    assert main(["simulate", *sim_args, "--out", str(log), "--truth", str(truth)]) == 0
    assert main(["replay", str(log), "--jsonl", str(out), "--quiet"]) == 0
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert lines and lines[-1].get("final") is True
    return lines[-1], json.loads(truth.read_text())


def test_short_high_dynamics_drive_replays_within_1_percent(tmp_path: Path) -> None:
    """Four minutes of sporty driving (the paper's GT car, 2038 kg, default noise)."""
    final, truth = _replay_final(
        tmp_path, "--mass", "2038", "--profile", "high", "--duration", "240", "--seed", "1"
    )
    err = final["mass_kg"] / truth["mass_kg"] - 1
    assert abs(err) <= 0.01, (
        f"final estimate {final['mass_kg']:.0f} kg ({100 * err:+.2f} %, {final['status']}) "
        f"for a true {truth['mass_kg']:.0f} kg"
    )
