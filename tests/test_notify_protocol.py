"""sd_notify on a real AF_UNIX datagram socket (path and abstract names), and the daemon's use."""

from __future__ import annotations

import os
import socket
import uuid
from pathlib import Path

import pytest

from canmass.shell.notify import Notifier
from daemon_fakes import make_rigs


def _datagrams(sock: socket.socket) -> list[dict[str, str]]:
    out = []
    while True:
        try:
            data = sock.recv(4096, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return out
        out.append(dict(line.split("=", 1) for line in data.decode().split("\n")))


@pytest.fixture
def notify_socket(tmp_path: Path):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    path = str(tmp_path / "notify.sock")
    sock.bind(path)
    yield sock, path
    sock.close()


@pytest.fixture
def rig(tmp_path: Path):
    yield from make_rigs(tmp_path)


def test_ready_status_watchdog_stopping_on_a_path_socket(notify_socket) -> None:
    sock, path = notify_socket
    n = Notifier(env={"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "4000000"})
    assert n.enabled and n.watchdog_interval_s == 2.0
    assert n.ready("bus open")
    assert n.watchdog()
    assert n.status("VALID 2038±10 kg")
    assert n.status("VALID 2038±10 kg")  # unchanged: not sent again
    assert n.stopping("stopping: SIGTERM")
    got = _datagrams(sock)
    assert got == [
        {"READY": "1", "STATUS": "bus open"},
        {"WATCHDOG": "1"},
        {"STATUS": "VALID 2038±10 kg"},
        {"STOPPING": "1", "STATUS": "stopping: SIGTERM"},
    ]
    n.close()


def test_abstract_socket_name() -> None:
    name = f"canmass-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    try:
        n = Notifier(env={"NOTIFY_SOCKET": "@" + name})
        assert n.ready("x")
        assert _datagrams(sock) == [{"READY": "1", "STATUS": "x"}]
    finally:
        sock.close()


def test_without_notify_socket_everything_is_a_noop() -> None:
    n = Notifier(env={})
    assert not n.enabled and n.watchdog_interval_s is None
    assert n.ready("x") is False and n.watchdog() is False


def test_watchdog_for_another_pid_is_ignored(notify_socket) -> None:
    _, path = notify_socket
    env = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(os.getpid() + 1)}
    assert Notifier(env=env).watchdog_interval_s is None
    env["WATCHDOG_PID"] = str(os.getpid())
    assert Notifier(env=env).watchdog_interval_s == 0.5
    env["WATCHDOG_USEC"] = "bogus"
    assert Notifier(env=env).watchdog_interval_s is None


def test_vanished_socket_is_counted_not_fatal(tmp_path: Path) -> None:
    n = Notifier(env={"NOTIFY_SOCKET": str(tmp_path / "gone.sock")})
    assert n.ready("x") is False and n.failed == 1


def test_daemon_sends_ready_then_watchdog_at_half_the_period(rig, notify_socket) -> None:
    sock, path = notify_socket
    r = rig(notifier=Notifier(env={"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"}))
    assert _datagrams(sock) == []
    r.start()
    first = _datagrams(sock)
    assert first[0]["READY"] == "1" and "bus open" in first[0]["STATUS"]
    t0 = r.clock.t
    r.run(5.0, frames=True)
    got = first[1:] + _datagrams(sock)
    watchdogs = sum(1 for d in got if d.get("WATCHDOG") == "1")
    assert watchdogs == 1 + int((r.clock.t - t0) / 1.0 + 1e-9)  # every 1 s = half of 2 s
    statuses = [d["STATUS"] for d in got if "STATUS" in d]
    assert statuses and statuses[-1].startswith("VALID ")
    r.close()
    last = _datagrams(sock)[-1]
    assert last["STOPPING"] == "1"
