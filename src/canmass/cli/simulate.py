"""``canmass simulate``: a drive with a known mass, written as a CAN log (and a truth JSON)."""

from __future__ import annotations

import argparse
import math
import sys
import time

from canmass.config import ConfigError, load_config
from canmass.dbc import DbcError, load_dbc
from canmass.sim.profiles import PROFILES


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate a drive with a known mass and write it as a CAN log",
        description=(
            "Simulate a drive of the configured vehicle (physics at 1 kHz: grades, rolling and air "
            "resistance, gear shifts, coasting, braking, wind, bends, tyre slip) and write the CAN "
            "frames the config's DBC and roles describe. The log format follows the extension "
            "(.log = candump -L; .asc, .blf, .csv, ... via python-can)."
        ),
    )
    p.add_argument("--mass", type=float, required=True, metavar="KG", help="true total mass")
    p.add_argument("--profile", choices=sorted(PROFILES), default="low", help="driving style")
    p.add_argument("--duration", type=float, default=600.0, metavar="S", help="seconds (600)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (0)")
    p.add_argument("--out", required=True, metavar="LOG", help="log file to write")
    p.add_argument("--truth", metavar="JSON", help="write the true mass, f_r, c_x, ... here")
    p.add_argument("--config", metavar="CFG", help="vehicle config (default: the bundled one)")
    p.add_argument(
        "--load-change",
        action="append",
        default=[],
        metavar="T:KG",
        help="at T seconds the mass becomes KG (T:+KG / T:-KG: changes by KG); repeatable",
    )
    p.add_argument(
        "--noise", type=float, default=1.0, metavar="SCALE", help="sensor noise scale (1)"
    )
    p.add_argument(
        "--torque-offset",
        type=float,
        default=0.0,
        metavar="NM",
        help="error of the ECU's torque signals while a gear is engaged (0: exact)",
    )
    p.add_argument(
        "--noise-correlation",
        type=float,
        default=0.0,
        metavar="S",
        help="correlation time of the sensor noise (0: white; e.g. 0.1 for an ECU that "
        "low-passes its signals)",
    )
    p.set_defaults(func=run)


def _check_writable_format(path: str) -> str | None:
    """A one-line reason when python-can cannot write a log with this name's extension."""
    from pathlib import Path

    from can.io.logger import MESSAGE_WRITERS

    suffixes = [x.lower() for x in Path(path).suffixes]
    if suffixes and suffixes[-1] == ".gz":
        suffixes = suffixes[:-1]
    if not suffixes or suffixes[-1] not in MESSAGE_WRITERS:
        known = ", ".join(sorted(MESSAGE_WRITERS))
        return f"--out {path}: unknown log format (known extensions: {known}, optionally .gz)"
    return None


def run(args: argparse.Namespace) -> int:
    def fail(msg: str) -> int:
        print(f"canmass simulate: {msg}", file=sys.stderr)
        return 2

    from canmass.sim import parse_load_change, resolve_load_changes, simulate

    if not args.mass > 0:
        return fail(f"--mass: must be > 0, got {args.mass:g}")
    if not args.duration > 0:
        return fail(f"--duration: must be > 0, got {args.duration:g}")
    if not args.noise >= 0:
        return fail(f"--noise: must be >= 0, got {args.noise:g}")
    if not math.isfinite(args.torque_offset):
        return fail(f"--torque-offset: must be a number of N m, got {args.torque_offset:g}")
    if not (math.isfinite(args.noise_correlation) and args.noise_correlation >= 0):
        return fail(f"--noise-correlation: must be >= 0 s, got {args.noise_correlation:g}")
    try:
        cfg = load_config(args.config)
    except ConfigError as e:
        for pr in e.problems:
            if pr.severity == "error":
                print(pr, file=sys.stderr)
        return 2
    try:
        db = load_dbc(cfg.dbc).db
    except DbcError as e:
        return fail(str(e))
    err = _check_writable_format(args.out)
    if err:
        return fail(err)
    try:
        changes = resolve_load_changes(args.mass, [parse_load_change(x) for x in args.load_change])
    except ValueError as e:
        return fail(f"--load-change: {e}")
    if not cfg.vehicle.mass_min_kg <= args.mass <= cfg.vehicle.mass_max_kg:
        print(
            f"canmass simulate: warning: --mass {args.mass:g} kg lies outside the config's "
            f"mass_min_kg..mass_max_kg ({cfg.vehicle.mass_min_kg:g}..{cfg.vehicle.mass_max_kg:g})",
            file=sys.stderr,
        )
    start = time.perf_counter()
    try:
        result = simulate(
            cfg,
            mass_kg=args.mass,
            profile=args.profile,
            duration_s=args.duration,
            seed=args.seed,
            noise_scale=args.noise,
            torque_offset_nm=args.torque_offset,
            noise_correlation_s=args.noise_correlation,
            load_changes=changes,
            db=db,
        )
    except KeyError as e:
        return fail(f"{cfg.path}:{e.args[0]}")
    try:
        result.write(args.out, args.truth)
    except (OSError, ValueError) as e:
        return fail(f"cannot write: {e}")
    for w in result.truth["warnings"]:
        print(f"canmass simulate: warning: {w}", file=sys.stderr)
    st = result.truth["stats"]
    print(
        f"wrote {args.out}: {len(result.frames)} frames, {args.duration:g} s, {args.profile}, "
        f"{args.mass:g} kg, {st['distance_m'] / 1000:.1f} km, v mean {st['v_mean_kmh']:.0f} km/h "
        f"({time.perf_counter() - start:.1f} s)",
        file=sys.stderr,
    )
    if args.truth:
        print(f"wrote {args.truth}", file=sys.stderr)
    return 0
