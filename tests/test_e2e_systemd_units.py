"""The shipped systemd units: `systemd-analyze verify` clean, offline exposure <= 1.5 (issue 6, 7).

Runs natively (no vcan needed). The units expect /usr/local/bin/canmass; the copy verified here
points ExecStart at this environment's `canmass` instead (verify checks that the binary exists),
nothing else is changed.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
UNITS = {"canmass.service": "canmass.service", "canmass@.service": "canmass@vcan0.service"}
EXPOSURE_MAX = 1.5
INSTALLED = "/usr/local/bin/canmass"


def _analyze() -> str:
    exe = shutil.which("systemd-analyze")
    if exe is None:
        msg = "systemd-analyze missing (apt-get install systemd)"
        if os.environ.get("CI", "").lower() in {"1", "true", "yes"}:
            pytest.fail(msg)
        pytest.skip(msg)
    return exe


def _unit_copy(src_name: str, dst_name: str, tmp_path: Path) -> Path:
    text = (ROOT / "systemd" / src_name).read_text()
    assert INSTALLED in text, f"{src_name}: ExecStart no longer uses {INSTALLED}"
    script = Path(sys.executable).parent / "canmass"
    assert script.exists(), f"no canmass console script next to {sys.executable}"
    dst = tmp_path / dst_name
    dst.write_text(text.replace(INSTALLED, str(script)))
    if dst_name != src_name:  # the template must be findable next to its instance
        (tmp_path / src_name).write_text(dst.read_text())
    return dst


@pytest.mark.parametrize("src_name", sorted(UNITS))
def test_unit_verifies_clean(src_name: str, tmp_path: Path) -> None:
    exe = _analyze()
    unit = _unit_copy(src_name, UNITS[src_name], tmp_path)
    res = subprocess.run(
        [exe, "verify", unit.name], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    out = (res.stdout + res.stderr).strip()
    assert res.returncode == 0, out
    assert unit.name not in out, out


@pytest.mark.parametrize("src_name", sorted(UNITS))
def test_unit_exposure_at_most_1_5(src_name: str, tmp_path: Path) -> None:
    exe = _analyze()
    unit = _unit_copy(src_name, UNITS[src_name], tmp_path)
    res = subprocess.run(
        [exe, "security", "--offline=yes", unit.name],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    m = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", res.stdout)
    assert m, f"no exposure line (exit {res.returncode}):\n{res.stdout[-1500:]}{res.stderr}"
    exposure = float(m.group(1))
    print(f"{unit.name}: exposure {exposure}")
    assert exposure <= EXPOSURE_MAX, res.stdout[-3000:]
