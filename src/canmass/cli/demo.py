"""``canmass demo``: the whole product on the bundled defaults, with nothing else installed.

Simulates a 10-minute drive of the default vehicle (the paper's GT sports car) with a known mass,
writes it as a candump log into a temporary directory, replays that log through the estimator
exactly like ``canmass replay`` (progress bar on stderr), prints a short convergence table and
draws ``demo.png``: the mass estimate with its ±2σ band against the true mass, the status over
time, and the speed of the drive. matplotlib is optional: without it the table is still printed.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from canmass.cli.progress import Progress
from canmass.sim.profiles import PROFILES

STATUS_COLORS = {
    "NO_DATA": "#d9d9d9",
    "CONVERGING": "#fde8b5",
    "VALID": "#cdebc5",
    "LOAD_CHANGE": "#f7c6c6",
    "STALE": "#c9d7ee",
    "FAULT": "#e0b8e8",
    "OUT_OF_RANGE": "#f3d1a8",
}


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "demo",
        help="simulate a 10-minute drive, estimate its mass, print a table and draw demo.png",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", metavar="DIR", default=".", help="where demo.png goes (default: .)")
    p.add_argument("--duration", type=float, default=600.0, metavar="S", help="seconds (600)")
    p.add_argument("--seed", type=int, default=1, metavar="N", help="random seed (1)")
    p.add_argument("--mass", type=float, default=2038.0, metavar="KG", help="true mass (2038)")
    p.add_argument("--profile", choices=sorted(PROFILES), default="high", help="driving (high)")
    p.add_argument("--load-change", metavar="T:KG", help="a load change, e.g. 300:+300")
    p.add_argument("--estimator", choices=("tls", "rls"), help="override estimator.method")
    p.add_argument("--keep-log", action="store_true", help="also copy demo.log/demo.json to DIR")
    p.set_defaults(func=main)


def _fail(msg: str) -> int:
    print(f"canmass demo: {msg}", file=sys.stderr)
    return 2


def main(args: argparse.Namespace) -> int:
    from canmass.config import ConfigError, load_config
    from canmass.core.pipeline import Pipeline
    from canmass.dbc import DbcError, load_dbc
    from canmass.shell.logs import LogError, TolerantLog
    from canmass.sim import parse_load_change, resolve_load_changes, simulate

    if not args.duration > 0:
        return _fail(f"--duration: must be > 0, got {args.duration:g}")
    out_dir = Path(args.out)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return _fail(f"--out {out_dir}: cannot create: {e.strerror or e}")
    try:
        changes = (
            resolve_load_changes(args.mass, [parse_load_change(args.load_change)])
            if args.load_change
            else []
        )
    except ValueError as e:
        return _fail(f"--load-change: {e}")
    try:
        cfg = load_config(None)
        db = load_dbc(cfg.dbc).db
    except (ConfigError, DbcError) as e:  # the bundled files: only a broken install
        return _fail(f"bundled config: {e}")

    print(
        f"canmass demo: {cfg.vehicle.name}, {args.mass:g} kg, {args.profile} dynamics, "
        f"{args.duration:g} s (seed {args.seed})",
        file=sys.stderr,
    )
    t_start = time.perf_counter()
    sim = simulate(
        cfg,
        mass_kg=args.mass,
        profile=args.profile,
        duration_s=args.duration,
        seed=args.seed,
        load_changes=changes,
        db=db,
    )
    with tempfile.TemporaryDirectory(prefix="canmass-demo-") as tmp:
        log_path = Path(tmp) / "demo.log"
        truth_path = Path(tmp) / "demo.json"
        sim.write(log_path, truth_path)
        print(
            f"simulated {len(sim.frames)} frames into {log_path.name} "
            f"({time.perf_counter() - t_start:.1f} s)",
            file=sys.stderr,
        )
        if args.keep_log:
            (out_dir / "demo.log").write_bytes(log_path.read_bytes())
            (out_dir / "demo.json").write_bytes(truth_path.read_bytes())
        try:
            pipe = Pipeline(cfg, db, method=args.estimator)
            log = TolerantLog(log_path)
            series = replay(pipe, log, Progress("replay", lines=True))
        except (ConfigError, LogError) as e:
            return _fail(str(e))
    t0 = float(sim.truth["t0"])
    rows = [(e.t - t0, e.mass_kg, e.mass_std_kg, e.status.name) for e in series]
    print(table(rows, sim.truth))
    png = out_dir / "demo.png"
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        print(
            "canmass demo: matplotlib is not installed, so no demo.png "
            "(pip install 'canmass[plot]')",
            file=sys.stderr,
        )
        return 0
    try:
        plot(rows, sim, png, method=pipe.method)
    except Exception as e:  # backend or file problems: the table is already printed
        return _fail(f"{png}: cannot draw: {e}")
    print(f"wrote {png}", file=sys.stderr)
    return 0


def replay(pipe: Any, frames: Any, progress: Progress | None = None) -> list:
    """Feed frames through ``pipe`` as ``canmass replay`` does; all estimates."""
    from canmass.core.pipeline import feed_batches

    frac = getattr(frames, "progress", None)

    def show() -> None:
        p = frac() if progress is not None and frac is not None else None
        if p is not None:
            progress.show(p)

    out = list(feed_batches(pipe, frames, after_batch=show))
    out.extend(pipe.finish())
    if progress is not None:
        progress.show(1.0)
        progress.close()
    return out


def table(rows: list[tuple[float, float, float, str]], truth: dict) -> str:
    """Convergence table: a row at a few times of the drive and the final estimate."""
    from canmass.sim import mass_at

    if not rows:
        return "no estimates"
    duration = float(truth["duration_s"])
    marks = [t for t in (30, 60, 100, 150, 200, 300, 400, 500, 600, 900, 1200) if t < duration]
    marks.append(rows[-1][0])
    head = f"{'time s':>7}  {'mass kg':>8}  {'±2σ kg':>7}  {'status':<12} {'truth kg':>8}"
    lines = [f"{head}  {'error':>7}"]
    for mark in marks:
        row = next((r for r in rows if r[0] >= mark - 1e-6), rows[-1])
        t, m, s, st = row
        true = mass_at(truth, t)
        if math.isfinite(m):
            err = f"{100 * (m / true - 1):+6.2f}%"
            ms = f"{m:8.0f}"
            sd = f"{2 * s:7.0f}" if math.isfinite(s) else f"{'-':>7}"
        else:
            err, ms, sd = f"{'-':>7}", f"{'-':>8}", f"{'-':>7}"
        lines.append(f"{t:7.0f}  {ms}  {sd}  {st:<12} {true:8.0f}  {err}")
    return "\n".join(lines)


def plot(rows: list[tuple[float, float, float, str]], sim: Any, png: Path, method: str) -> None:
    """mass ± 2σ vs truth (status shading behind), and the drive's speed below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Patch

    from canmass.sim import mass_at

    t = np.array([r[0] for r in rows])
    m = np.array([r[1] for r in rows])
    s = np.array([r[2] for r in rows])
    status = [r[3] for r in rows]
    truth = sim.truth
    true = np.array([mass_at(truth, x) for x in t])
    fig, (ax, axs, axv) = plt.subplots(
        3, 1, figsize=(10, 6.6), sharex=True, gridspec_kw={"height_ratios": [3.2, 0.28, 1]}
    )
    # status over time as a coloured strip of its own
    seen: dict[str, bool] = {}
    start = 0
    for i in range(1, len(t) + 1):
        if i == len(t) or status[i] != status[start]:
            end = t[i] if i < len(t) else t[-1]
            axs.axvspan(t[start], end, color=STATUS_COLORS.get(status[start], "#eeeeee"), lw=0)
            seen[status[start]] = True
            start = i
    axs.set_yticks([])
    axs.set_ylabel("status", rotation=0, ha="right", va="center", fontsize=9)
    axs.legend(
        handles=[Patch(color=STATUS_COLORS[k], label=k) for k in STATUS_COLORS if k in seen],
        loc="center left",
        bbox_to_anchor=(1.0, 0.5),
        fontsize=7,
        frameon=False,
    )
    ok = np.isfinite(m) & np.isfinite(s)
    ax.fill_between(
        t[ok],
        (m - 2 * s)[ok],
        (m + 2 * s)[ok],
        color="#1f77b4",
        alpha=0.25,
        lw=0,
        label="±2σ",
    )
    ax.plot(t[ok], m[ok], color="#1f77b4", lw=1.6, label=f"estimate ({method.upper()})")
    ax.step(t, true, where="post", color="black", lw=1.4, ls="--", label="true mass")
    for band in (0.01,):
        ax.plot(t, true * (1 + band), color="black", lw=0.6, ls=":", alpha=0.7)
        ax.plot(t, true * (1 - band), color="black", lw=0.6, ls=":", alpha=0.7, label="±1 %")
    lo = float(np.nanmin(true)) * 0.94
    hi = float(np.nanmax(true)) * 1.06
    ax.set_ylim(lo, hi)
    ax.set_ylabel("mass [kg]")
    final = rows[-1]
    err = 100 * (final[1] / mass_at(truth, final[0]) - 1) if math.isfinite(final[1]) else math.nan
    ax.set_title(
        f"canmass demo: {truth['vehicle']}, {truth['profile']} dynamics, seed {truth['seed']} - "
        f"final {final[1]:.0f} ± {2 * final[2]:.0f} kg (2σ), error {err:+.2f} %",
        fontsize=10,
    )
    ax.legend(loc="lower right", fontsize=8, framealpha=0.9)
    ax.grid(alpha=0.3)
    d = sim.drive
    step = 100  # 10 Hz is plenty for the picture
    axv.plot(d.t[::step], d.v[::step] * 3.6, color="#555555", lw=0.8)
    axv.set_ylabel("speed [km/h]")
    axv.set_xlabel("time [s]")
    axv.grid(alpha=0.3)
    axv.set_xlim(0, float(truth["duration_s"]))
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
