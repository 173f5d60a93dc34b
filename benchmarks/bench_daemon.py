"""CPU of the daemon's receive→core path on a saturated 1 Mbit/s bus (issue 5 benchmark).

On a saturated 1 Mbit/s bus (≈ 8 000 frames/s of 8-byte standard frames, ~125 bits each) the
kernel filters that ``canmass run`` installs leave only the configured IDs; with the default
DBC's traffic mix those are ≈ 450 frames/s (four 10 ms messages, Brake at 20 ms, Ambient at 1 s).
So the daemon's CPU share is (cost per configured frame) × (configured frame rate).

Measured natively with python-can's ``virtual`` bus and per-thread CPU time
(``time.thread_time``), all in this run:

* baseline — a bare ``bus.recv()`` loop draining the same frames;
* daemon   — ``Daemon.step()`` (recv + batching + ``Pipeline.feed`` + publishing) until every
  frame was received; it must receive and decode every configured frame (none lost);
* core     — ``Pipeline.feed`` alone, for reference;
* socketcan — python-can's socketcan receive code on an AF_UNIX stand-in socket (this host's
  kernel has no CAN), to estimate the daemon's cost on a real socketcan bus.

Frames come from the project's simulator (``canmass.sim``), a 60 s drive of the default car.
Prints per-frame costs, the ratio to the baseline and the derived CPU %. Exit 1 if the goal
(< 5 % of one core, no frame lost) is missed. Usage: ``python benchmarks/bench_daemon.py``.
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import sys
import time
from typing import Any

import can

from canmass.config import load_config
from canmass.core.pipeline import Pipeline
from canmass.dbc import load_config_dbc
from canmass.shell.bus import ManagedBus
from canmass.shell.daemon import Daemon, DaemonOptions
from canmass.shell.output import OutputCodec
from canmass.sim.scenario import simulate

BUS_BITRATE = 1_000_000
BITS_PER_FRAME = 125  # 8-byte standard frame: 111 bits + typical bit stuffing
GOAL_CPU_PERCENT = 5.0
_chan = itertools.count()


def configured_rate(db: Any, ids: frozenset[int]) -> float:
    """Frames/s of the configured IDs, from the DBC's ``GenMsgCycleTime``."""
    rate = 0.0
    for msg in db.messages:
        if msg.frame_id in ids and msg.cycle_time:
            rate += 1000.0 / msg.cycle_time
    return rate


def _virtual_pair(filters: list[dict]) -> tuple[can.BusABC, can.BusABC]:
    ch = f"bench-{next(_chan)}"
    rx = can.Bus(interface="virtual", channel=ch, can_filters=filters)
    tx = can.Bus(interface="virtual", channel=ch, preserve_timestamps=True)
    return rx, tx


def bench_bare_recv(msgs: list[can.Message], filters: list[dict]) -> float:
    """CPU seconds per frame of a bare ``recv`` loop over the queued frames."""
    rx, tx = _virtual_pair(filters)
    for m in msgs:
        tx.send(m)
    n = 0
    c0 = time.thread_time()
    while rx.recv(0.0) is not None:
        n += 1
    c1 = time.thread_time()
    rx.shutdown()
    tx.shutdown()
    assert n == len(msgs), (n, len(msgs))
    return (c1 - c0) / n


def bench_socketcan_like_recv(frames: int = 24_000) -> float:
    """CPU seconds per frame of python-can's socketcan receive path, natively on this host.

    The host kernel has no AF_CAN, so the kernel side is an AF_UNIX datagram socket carrying
    16-byte ``struct can_frame`` datagrams; the receive side is exactly what
    ``SocketcanBus._recv_internal`` runs: ``select`` then ``capture_message`` (``recvmsg`` with
    the ``SO_TIMESTAMPNS`` ancillary data, frame parsing, ``can.Message``).
    """
    import select
    import socket

    from can.interfaces.socketcan import constants
    from can.interfaces.socketcan import socketcan as sc

    tx, rx = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, constants.SO_TIMESTAMPNS, 1)
    data = sc.build_can_frame(can.Message(arbitration_id=0xC0, data=bytes(8), is_extended_id=False))
    burst = 8  # below net.unix.max_dgram_qlen, so the sender never blocks
    cpu = 0.0
    for _ in range(frames // burst):
        for _ in range(burst):
            tx.send(data)
        c0 = time.thread_time()
        for _ in range(burst):
            select.select([rx], [], [], 0.0)
            sc.capture_message(rx)
        cpu += time.thread_time() - c0
    tx.close()
    rx.close()
    return cpu / (frames // burst * burst)


def bench_daemon(msgs: list[can.Message], cfg: Any, db: Any) -> tuple[float, int, dict[str, int]]:
    """CPU seconds per frame of the daemon loop; also frames received and the core counters."""
    pipeline = Pipeline(cfg, db)
    codec = OutputCodec.from_db(
        db,
        cfg.output.message,
        mass_min_kg=cfg.vehicle.mass_min_kg,
        mass_max_kg=cfg.vehicle.mass_max_kg,
        mass_prior_kg=cfg.vehicle.mass_prior_kg,
    )
    ch = f"bench-{next(_chan)}"

    def factory(filters: list[dict]) -> can.BusABC:
        return can.Bus(interface="virtual", channel=ch, can_filters=filters)

    daemon = Daemon(
        cfg,
        pipeline,
        codec,
        ManagedBus(factory, pipeline.can_filters()),
        DaemonOptions(state_interval_s=0),
    )
    daemon.start()
    tx = can.Bus(interface="virtual", channel=ch, preserve_timestamps=True)
    for m in msgs:
        tx.send(m)
    c0 = time.thread_time()
    while daemon.counters["rx_frames"] < len(msgs):
        daemon.step()
    c1 = time.thread_time()
    received = daemon.counters["rx_frames"]
    pipeline.finish()  # decode what is still pending, so ``decoded`` covers every frame
    daemon.stop("done")
    daemon.finish()
    tx.shutdown()
    return (c1 - c0) / received, received, dict(pipeline.counters)


def bench_core(msgs: list[Any], cfg: Any, db: Any, batch: int = 256) -> float:
    pipeline = Pipeline(cfg, db)
    c0 = time.thread_time()
    for i in range(0, len(msgs), batch):
        pipeline.feed(msgs[i : i + batch])
    c1 = time.thread_time()
    return (c1 - c0) / len(msgs)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated drive length")
    ap.add_argument("--repeat", type=int, default=3, help="runs per measurement (best taken)")
    args = ap.parse_args(argv)

    cfg = load_config(None)
    db = load_config_dbc(cfg).db
    sim = simulate(cfg, mass_kg=2038.0, profile="low", duration_s=args.seconds, db=db)
    probe = Pipeline(cfg, db)
    ids, filters = probe.ids, probe.can_filters()
    msgs = [m for m in sim.frames.can_messages() if m.arbitration_id in ids]
    rate = configured_rate(db, ids)
    saturated = BUS_BITRATE / BITS_PER_FRAME

    bare = [bench_bare_recv(msgs, filters) for _ in range(args.repeat)]
    runs = [bench_daemon(msgs, cfg, db) for _ in range(args.repeat)]
    core = [bench_core(msgs, cfg, db) for _ in range(args.repeat)]
    sock_like = min(bench_socketcan_like_recv() for _ in range(args.repeat))
    per_frame = min(r[0] for r in runs)
    lost = max(len(msgs) - r[1] for r in runs)
    undecoded = max(len(msgs) - r[2]["decoded"] for r in runs)
    b = min(bare)
    cpu = per_frame * rate * 100.0
    cpu_all = per_frame * saturated * 100.0

    print(f"frames: {len(msgs)} configured frames of a {args.seconds:g} s simulated drive")
    print(
        f"bus: 1 Mbit/s saturated ~ {saturated:.0f} frames/s; default DBC mix after kernel "
        f"filters: {rate:.0f} configured frames/s ({len(ids)} ids)"
    )
    print(f"baseline bare bus.recv loop : {b * 1e6:7.2f} us/frame (virtual bus)")
    print(
        f"daemon recv -> core        : {per_frame * 1e6:7.2f} us/frame  "
        f"= {per_frame / b:.1f} x baseline (runs: "
        + ", ".join(f"{r[0] * 1e6:.2f}" for r in runs)
        + ")"
    )
    print(
        f"core Pipeline.feed only    : {min(core) * 1e6:7.2f} us/frame (median "
        f"{statistics.median(core) * 1e6:.2f})"
    )
    print(
        f"CPU of one core            : {cpu:.2f} % at {rate:.0f} frames/s "
        f"(goal < {GOAL_CPU_PERCENT:g} %)"
    )
    print(f"  (if all {saturated:.0f} frames/s were configured ids: {cpu_all:.1f} %)")
    on_socketcan = per_frame - b + sock_like
    print(
        f"socketcan recv path        : {sock_like * 1e6:7.2f} us/frame (select + capture_message "
        f"on an AF_UNIX stand-in) -> daemon on socketcan ~ {on_socketcan * 1e6:.2f} us/frame = "
        f"{on_socketcan * rate * 100:.2f} % at {rate:.0f} frames/s"
    )
    print(f"frames lost: {lost}, not decoded: {undecoded}")
    ok = max(cpu, on_socketcan * rate * 100) < GOAL_CPU_PERCENT and lost == 0 and undecoded == 0
    print("goal met" if ok else "GOAL NOT MET")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
