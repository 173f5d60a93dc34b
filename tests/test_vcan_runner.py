"""tests/with_vcan.py itself: exit status and output pass through, timeouts, plain refusals.

Runs natively: one short guest boot (or a native run where the kernel has vcan).
"""

from __future__ import annotations

import gzip
import subprocess
import sys
import time
from pathlib import Path

import pytest

RUNNER = Path(__file__).resolve().parent / "with_vcan.py"
sys.path.insert(0, str(RUNNER.parent))
import with_vcan  # noqa: E402


def runner(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(RUNNER), *args], capture_output=True, text=True, timeout=timeout
    )


def test_cpio_newc_archive_lists_with_cpio(tmp_path: Path) -> None:
    data = with_vcan.cpio_newc(
        [("bin", 0o040755, b""), ("bin/x", 0o100755, b"abc"), ("init", 0o100755, b"#!/bin/sh\n")]
    )
    assert len(data) % 4 == 0
    res = subprocess.run(["cpio", "-it"], input=data, capture_output=True, timeout=30)
    assert res.returncode == 0, res.stderr
    assert res.stdout.decode().split() == ["bin", "bin/x", "init"]


def test_initramfs_has_busybox_init_and_the_can_modules(tmp_path: Path) -> None:
    try:
        kv, _ = with_vcan.find_kernel(None)
        out = tmp_path / "initrd.gz"
        with_vcan.build_initramfs(kv, out, "loose")
    except with_vcan.NoVcan as e:
        pytest.skip(f"no guest kernel here: {e}")
    res = subprocess.run(
        ["cpio", "-it"], input=gzip.decompress(out.read_bytes()), capture_output=True, timeout=60
    )
    names = set(res.stdout.decode().split())
    assert {"init", "bin/busybox", "lib/mod/vcan.ko", "lib/mod/can-raw.ko"} <= names


def test_exit_status_and_output_pass_through() -> None:
    res = runner("--timeout", "240", "--", "sh", "-c", "echo to-out; echo to-err >&2; exit 7")
    assert res.returncode == 7, res.stderr
    assert res.stdout.splitlines() == ["to-out"], res.stdout
    assert "to-err" in res.stderr.splitlines(), res.stderr


def test_timeout_kills_and_returns_124() -> None:
    t0 = time.monotonic()
    res = runner("--timeout", "3", "--", "sleep", "600")
    assert res.returncode == with_vcan.EXIT_TIMEOUT, res.stderr
    assert "timeout" in res.stderr
    assert time.monotonic() - t0 < 60


def test_refusal_is_one_plain_line() -> None:
    res = runner("--mode", "qemu", "--kernel", "0.0.0-none", "--", "true")
    assert res.returncode == with_vcan.EXIT_NO_VCAN
    lines = [ln for ln in res.stderr.splitlines() if "cannot provide vcan0" in ln]
    assert len(lines) == 1 and "/boot/vmlinuz-0.0.0-none" in lines[0], res.stderr
