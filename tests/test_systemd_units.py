"""The systemd units: hardened (exposure ≤ 1.5), ``systemd-analyze verify`` clean, runnable."""

from __future__ import annotations

import configparser
import gzip
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from canmass.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
UNITS = ROOT / "systemd"
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze is not installed")
#: The console script of this environment: an existing ExecStart for ``verify``.
CANMASS_BIN = Path(sys.executable).with_name("canmass")


def _service(name: str) -> dict[str, list[str]]:
    """``[Service]`` keys of a unit → every value given (keys may repeat)."""
    out: dict[str, list[str]] = {}
    section = None
    for line in (UNITS / name).read_text().splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        out.setdefault(f"{section}.{key}", []).append(value)
    return out


def _analyze(*args: str) -> subprocess.CompletedProcess[str]:
    assert ANALYZE is not None
    return subprocess.run([ANALYZE, *args], capture_output=True, text=True, timeout=60, check=False)


@pytest.mark.parametrize("unit", ["canmass.service", "canmass@.service"])
def test_unit_essentials(unit: str) -> None:
    s = _service(unit)
    assert s["Service.Type"] == ["notify"]
    assert s["Service.Restart"] == ["on-failure"]
    assert s["Service.WatchdogSec"] and s["Service.NotifyAccess"] == ["main"]
    families = s["Service.RestrictAddressFamilies"][0].split()
    assert set(families) == {"AF_CAN", "AF_UNIX", "AF_NETLINK"}
    assert s["Service.DynamicUser"] == ["yes"] and s["Service.StateDirectory"] == ["canmass"]


@pytest.mark.parametrize(
    ("unit", "channel", "state"),
    [
        ("canmass.service", "can0", "/var/lib/canmass/state.json"),
        ("canmass@.service", "%i", "/var/lib/canmass/%i.json"),
    ],
)
def test_execstart_is_a_valid_canmass_run_command_line(unit: str, channel: str, state: str) -> None:
    argv = shlex.split(_service(unit)["Service.ExecStart"][0])
    assert argv[0] == "/usr/local/bin/canmass"
    args = build_parser().parse_args(argv[1:])
    assert args.command == "run" and args.interface == "socketcan"
    assert args.channel == channel and str(args.state) == state
    # the state lives in StateDirectory=canmass, the only writable place (ProtectSystem=strict)
    assert str(args.state).startswith("/var/lib/canmass/")


@needs_analyze
@pytest.mark.parametrize(
    ("unit", "instance"),
    [("canmass.service", None), ("canmass@.service", None), ("canmass@.service", "can0")],
)
def test_security_exposure_at_most_1_5(tmp_path: Path, unit: str, instance: str | None) -> None:
    path = UNITS / unit
    if instance:  # an instance name, as `systemctl start canmass@can0` would load it
        path = tmp_path / unit.replace("@.", f"@{instance}.")
        shutil.copy(UNITS / unit, path)
    res = _analyze("security", "--offline=yes", "--no-pager", str(path))
    m = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", res.stdout)
    assert m, res.stdout + res.stderr
    exposure = float(m.group(1))
    print(f"{path.name}: exposure {exposure}")
    assert exposure <= 1.5


def _verify_copy(tmp_path: Path, unit: str, instance: str | None = None) -> str:
    """``systemd-analyze verify`` of a copy whose ExecStart is this venv's ``canmass``."""
    assert CANMASS_BIN.exists(), CANMASS_BIN
    text = (UNITS / unit).read_text().replace("/usr/local/bin/canmass", str(CANMASS_BIN))
    (tmp_path / unit).write_text(text)
    target = tmp_path / (unit.replace("@.", f"@{instance}.") if instance else unit)
    res = _analyze("verify", "--no-pager", str(target))
    return (res.stdout + res.stderr).strip() + (
        "" if res.returncode == 0 else f" rc={res.returncode}"
    )


@needs_analyze
@pytest.mark.parametrize(
    ("unit", "instance"), [("canmass.service", None), ("canmass@.service", "can0")]
)
def test_verify_is_clean(tmp_path: Path, unit: str, instance: str | None) -> None:
    assert _verify_copy(tmp_path, unit, instance) == ""


@needs_analyze
def test_verify_check_does_catch_mistakes(tmp_path: Path) -> None:
    """The clean-verify check is not vacuous: a typo'd key and a missing binary are reported."""
    bad = (UNITS / "canmass.service").read_text().replace("Restart=", "Restrat=")
    (tmp_path / "canmass.service").write_text(bad)
    res = _analyze("verify", "--no-pager", str(tmp_path / "canmass.service"))
    out = res.stdout + res.stderr
    assert "Restrat" in out and "not executable" in out


def _documented_network_keys() -> set[str] | None:
    man = Path("/usr/share/man/man5/systemd.network.5.gz")
    if not man.exists():
        return None
    return set(re.findall(r"\\fI([A-Za-z]+)=\\fR", gzip.decompress(man.read_bytes()).decode()))


def test_network_example() -> None:
    cp = configparser.ConfigParser(strict=True)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read(UNITS / "80-can.network")
    assert cp["Match"]["Name"].startswith("can")
    assert cp["CAN"]["BitRate"] == "500K"
    assert cp["CAN"]["RestartSec"]  # restart-ms: automatic recovery from bus-off
    keys = _documented_network_keys()
    if keys is None:
        pytest.skip("systemd.network(5) is not installed to check the key names against")
    for section in cp.sections():
        for key in cp[section]:
            assert key in keys, f"{section}.{key} is not a systemd.network key"
