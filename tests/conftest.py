"""Test-suite wide marker handling.

- ``vcan`` tests need a real SocketCAN ``vcan0``. In a plain native run on a kernel without one
  they are deselected (``bash tests/run_all.sh`` runs them inside the QEMU guest of
  ``tests/with_vcan.py``). Asking for them explicitly (``-m vcan``) without a vcan0 skips them with
  the reason — except in CI (``CI=true``) or when ``CANMASS_VCAN_REQUIRED=1``: there a vcan test is
  never skipped; a missing vcan0 (or any skip inside a vcan test) is a failure naming the reason.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest


def vcan_required() -> bool:
    """True when a vcan test must run (CI, or the guest run of tests/run_all.sh)."""
    ci = os.environ.get("CI", "").strip().lower() in {"1", "true", "yes"}
    return ci or os.environ.get("CANMASS_VCAN_REQUIRED", "") == "1"


def vcan0_present() -> bool:
    """True when the running kernel has an interface called vcan0."""
    return Path("/sys/class/net/vcan0").exists()


def _vcan_reason() -> str:
    if os.environ.get("WITH_VCAN_GUEST"):
        return "no vcan0 inside the QEMU guest (tests/with_vcan.py failed to create it)"
    return (
        "no vcan0 on this kernel: run via "
        "`python3 tests/with_vcan.py -- .venv/bin/pytest -m vcan tests/vcan`"
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Deselect vcan tests in a native run that did not ask for them and has no vcan0."""
    if vcan0_present() or config.getoption("markexpr") or vcan_required():
        return
    keep, drop = [], []
    for item in items:
        (drop if item.get_closest_marker("vcan") else keep).append(item)
    if drop:
        config.hook.pytest_deselected(items=drop)
        items[:] = keep


def pytest_runtest_setup(item: pytest.Item) -> None:
    """A selected vcan test without vcan0: skip, or fail when vcan is required."""
    if item.get_closest_marker("vcan") and not vcan0_present():
        if vcan_required():
            pytest.fail(f"vcan test cannot run: {_vcan_reason()}", pytrace=False)
        pytest.skip(_vcan_reason())


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    """When vcan is required, a skip inside a vcan test is turned into a failure."""
    outcome = yield
    report = outcome.get_result()
    if (
        report.skipped
        and not hasattr(report, "wasxfail")
        and item.get_closest_marker("vcan")
        and vcan_required()
    ):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = f"vcan test skipped where it must run (CI): {reason}"
