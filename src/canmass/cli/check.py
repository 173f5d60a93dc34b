"""``canmass check``: validate a vehicle config and its DBC together, optionally against a log.

Every role's message and signal must exist in the DBC, its unit must be known and of the role's
dimension, the force model's roles must be present, vehicle values plausible, and the output
message must carry Mass, MassStd, Status and Counter. Errors print as ``FILE:KEY: reason`` and
exit 2; warnings are printed and do not fail. With a LOG: per role, the frames found, their rate,
the frames that fail to decode and the range of the SI values (a wrong unit or sign shows here),
the accelerometer against d(vehicle_speed)/dt, the yaw rate against the wheel speeds, and the
timing of the force's torque and of the accelerometer (``lag_check``: a signal that arrives late
biases the mass; ``delay_s`` aligns it), and whether the overrun rows agree with the rest
(``replay_checks``: the log replayed with and without them).
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

#: Plausible SI ranges per role (beyond them a unit or scale is probably wrong).
PLAUSIBLE: dict[str, tuple[float, float]] = {
    "vehicle_speed": (-20.0, 110.0),
    "wheel_speed_fl": (-20.0, 110.0),
    "wheel_speed_fr": (-20.0, 110.0),
    "wheel_speed_rl": (-20.0, 110.0),
    "wheel_speed_rr": (-20.0, 110.0),
    "acceleration": (-30.0, 30.0),
    "engine_speed": (-100.0, 1600.0),
    "clutch_torque": (-3000.0, 10000.0),
    "engine_torque": (-1000.0, 3000.0),
    "motor_torque": (-5000.0, 5000.0),
    "gear": (0.0, 20.0),
    "yaw_rate": (-2.0, 2.0),
    "ambient_temperature": (220.0, 340.0),
    "ambient_pressure": (50_000.0, 120_000.0),
}
CHUNK = 20_000
#: Mean |yaw_rate − wheels' yaw rate| (rad/s) above which ``check`` warns of an offset.
YAW_OFFSET_WARN = math.radians(0.1)
#: Below this speed (m/s) the wheels' yaw rate is too coarse to compare with.
YAW_CHECK_MIN_MPS = 3.0

WHEELS = ("wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr")

#: ``lag_check`` compares two signals in ``canmass.core.timing.BAND_HZ`` (0.2–2 Hz: above the
#: slow changes of grade and cruise, up to about twice the chain's 1 Hz cut-off), like the
#: chain's own timing stage. Largest lag searched, s.
LAG_MAX_S = 0.5
#: A lag is reported as measured when the peak correlation reaches this and the two halves of
#: the log agree within ``LAG_AGREE_S``; it is worth a warning beyond ``LAG_WARN_S``.
LAG_MIN_CORR = 0.5
LAG_AGREE_S = 0.02
LAG_WARN_S = 0.02
#: Moving time (s, at >= ``YAW_CHECK_MIN_MPS``, brake released) a lag needs.
LAG_MIN_S = 30.0
#: overrun check: warn when the masses with and without the overrun rows differ by more than this
#: many (combined) standard deviations. The two share the traction rows, so under a right loss
#: model the difference is small against that combined std: |z| ≤ 0.85 on 20 simulated 10-min
#: drives whose overrun losses follow the model; 13 of 20 above 1 with η in both directions.
OVERRUN_Z_WARN = 1.0


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "check",
        help="validate a config and its DBC (and optionally a log against them)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", metavar="CFG", help="vehicle YAML (default: the bundled one)")
    p.add_argument("log", metavar="LOG", nargs="?", help="a CAN log to check against the config")
    p.set_defaults(func=main)


def vehicle_problems(cfg: Any) -> list[Any]:
    """Plausibility of vehicle values beyond the schema's ranges (warnings)."""
    from canmass.config import Problem
    from canmass.core import filter as lowpass

    file = cfg.path
    veh = cfg.vehicle
    out: list[Problem] = []

    def warn(key: str, reason: str) -> None:
        out.append(Problem(file, key, reason, "warning"))

    r = veh.gear_ratios
    if len(r) > 1 and any(b >= a for a, b in itertools.pairwise(r)):
        warn("vehicle.gear_ratios", "should decrease from first to top gear")
    if veh.gear_inertia_kgm2 and cfg.force_model == "clutch_torque":
        total = [g * veh.final_drive_ratio for g in r]
        if total and (max(total) > 30 or min(total) < 1.0):
            warn("vehicle.gear_ratios", "overall ratios (gear x final) outside 1..30")
    if veh.mass_max_kg / veh.mass_min_kg > 6:
        warn("vehicle.mass_max_kg", "mass_min_kg..mass_max_kg spans more than a factor 6")
    area_per_t = veh.frontal_area_m2 / (veh.mass_min_kg / 1000)
    if area_per_t > 3.0:
        warn("vehicle.frontal_area_m2", f"{veh.frontal_area_m2:g} m^2 is large for the masses")
    sos = lowpass.design(cfg.filter, cfg.rate_hz)
    att = lowpass.attenuation_db(
        sos, min(cfg.filter.stopband_hz, cfg.rate_hz / 2 * 0.999), cfg.rate_hz
    )
    if att < 40.0:
        warn(
            "filter.stopband_hz",
            f"the order-{cfg.filter.order} Butterworth at {cfg.filter.cutoff_hz:g} Hz attenuates "
            f"only {att:.0f} dB at {cfg.filter.stopband_hz:g} Hz",
        )
    settle = lowpass.settling_time(sos, cfg.rate_hz)
    if cfg.gate.dilate_s < settle - 1e-9:
        warn(
            "gate.dilate_s",
            f"{cfg.gate.dilate_s:g} s is shorter than the filter's settling to 1 % of a step "
            f"({settle:g} s): excluded events leak into the rows after them",
        )
    return out


def timeout_problems(cfg: Any, plan: Any) -> list[Any]:
    """A role whose timeout is shorter than ~2 cycles of its message would be stale often."""
    from canmass.config import Problem

    out = []
    for (role, _i), (fid, _) in sorted(plan.sources.items()):
        mp = plan.messages[fid]
        cyc = mp.cycle_time_s
        if cyc and cfg.timeout_s(role) < 1.5 * cyc:
            key = f"timeouts_s.{role}"
            out.append(
                Problem(
                    cfg.path,
                    key,
                    f"{cfg.timeout_s(role):g} s is shorter than 1.5 cycles of {mp.name} "
                    f"({cyc:g} s): the role would be stale between frames",
                    "warning",
                )
            )
    return out


@dataclass
class RoleStats:
    role: str
    source: int
    message: str
    signal: str
    frame_id: int
    frames: int = 0
    short: int = 0
    out_of_range: int = 0
    lo: float = math.inf
    hi: float = -math.inf
    first: float = math.inf
    last: float = -math.inf
    ts: list[np.ndarray] = field(default_factory=list)
    vals: list[np.ndarray] = field(default_factory=list)

    @property
    def rate_hz(self) -> float:
        span = self.last - self.first
        return (self.frames - 1) / span if self.frames > 1 and span > 0 else 0.0


def scan_log(path: str, plan: Any) -> tuple[Any, dict[tuple[str, int], RoleStats], int]:
    """Decode the configured messages of a log in chunks; per source statistics."""
    from canmass.core.decode import decode_block
    from canmass.shell.logs import TolerantLog

    log = TolerantLog(path)
    stats: dict[tuple[str, int], RoleStats] = {}
    for key, (fid, j) in plan.sources.items():
        mp = plan.messages[fid]
        c = mp.codecs[j]
        stats[key] = RoleStats(key[0], key[1], mp.name, c.signal, fid)
    pend: dict[int, tuple[list[float], list[Any]]] = {fid: ([], []) for fid in plan.messages}
    unknown = 0
    n = 0

    def flush() -> None:
        for fid, (ts, data) in pend.items():
            if not ts:
                continue
            mp = plan.messages[fid]
            blk = decode_block(mp, ts, data)
            for j, codec in enumerate(mp.codecs):
                st = stats[codec.key]
                st.frames += len(ts)
                st.short += blk.short
                ok = blk.ok[:, j]
                st.out_of_range += int(np.count_nonzero(~ok & np.isfinite(blk.values[:, j])))
                st.first = min(st.first, ts[0])
                st.last = max(st.last, ts[-1])
                if ok.any():
                    v = blk.values[ok, j]
                    st.lo = min(st.lo, float(v.min()))
                    st.hi = max(st.hi, float(v.max()))
                    if sum(len(a) for a in st.ts) < 200_000:
                        st.ts.append(blk.ts[ok])
                        st.vals.append(v)
            ts.clear()
            data.clear()

    for msg in log:
        n += 1
        slot = pend.get(msg.arbitration_id)
        if slot is None or msg.is_error_frame or msg.is_remote_frame:
            unknown += 1
            continue
        slot[0].append(msg.timestamp)
        slot[1].append(msg.data)
        if n % CHUNK == 0:
            flush()
    flush()
    return log, stats, unknown


def _series(st: RoleStats | None) -> tuple[np.ndarray, np.ndarray] | None:
    if st is None or not st.ts:
        return None
    return np.concatenate(st.ts), np.concatenate(st.vals)


def sign_check(stats: dict[tuple[str, int], RoleStats]) -> float | None:
    """Correlation of the accelerometer with dv/dt (both smoothed over ~1 s); None if unknown."""
    acc, v = _series(stats.get(("acceleration", 0))), _series(stats.get(("vehicle_speed", 0)))
    if acc is None or v is None:
        return None
    (ta, va), (tv, vv) = acc, v
    t0, t1 = max(ta[0], tv[0]), min(ta[-1], tv[-1])
    if t1 - t0 < 10:
        return None
    grid = np.arange(t0, t1, 0.1)
    a = np.interp(grid, ta, va)
    s = np.interp(grid, tv, vv)
    k = np.ones(10) / 10
    a = np.convolve(a, k, "same")
    dv = np.gradient(np.convolve(s, k, "same"), 0.1)
    a, dv = a[10:-10], dv[10:-10]
    if np.std(a) == 0 or np.std(dv) == 0:
        return None
    return float(np.corrcoef(a, dv)[0, 1])


@dataclass
class YawCheck:
    """``yaw_rate`` against the wheel speeds' yaw rate, both smoothed over 1 s, while moving."""

    corr: float  #: correlation
    offset: float  #: mean of yaw_rate − wheels, rad/s (an offset, or a tyre-radius mismatch)
    scale_lo: float  #: yaw_rate per wheel yaw rate, LS of yaw on wheels (low: the wheels are noisy)
    scale_hi: float  #: the same from the reverse regression (high: the yaw rate is noisy)
    seconds: float  #: time compared


def yaw_check(stats: dict[tuple[str, int], RoleStats], track_m: float) -> YawCheck | None:
    """The yaw rate against ``(v_r − v_l)/track`` averaged over both axles; None if unknown.

    A wrong sign shows as a negative correlation, a wrong unit as a scale far from 1 (the true
    scale lies between the two regressions' slopes), an offset the ESC does not compensate as
    a mean difference (it also holds ``ε·v/track`` of a left/right tyre-radius mismatch ε).
    """
    from canmass.core.regress import wheel_yaw_rate

    yaw = _series(stats.get(("yaw_rate", 0)))
    found = [_series(stats.get((w, 0))) for w in WHEELS]
    wheels = [w for w in found if w is not None]
    if yaw is None or len(wheels) < len(WHEELS) or track_m <= 0:
        return None
    t0 = max([yaw[0][0], *(w[0][0] for w in wheels)])
    t1 = min([yaw[0][-1], *(w[0][-1] for w in wheels)])
    if t1 - t0 < 10:
        return None
    grid = np.arange(t0, t1, 0.01)  # finer than the frames: a coarser one aliases their noise
    fl, fr, rl, rr = (np.interp(grid, *w) for w in wheels)
    n = 100
    k = np.ones(n) / n
    r = np.convolve(np.interp(grid, *yaw), k, "same")[n:-n]
    rw = np.convolve(wheel_yaw_rate(fl, fr, rl, rr, track_m), k, "same")[n:-n]
    v = (0.25 * (fl + fr + rl + rr))[n:-n]
    moving = v >= YAW_CHECK_MIN_MPS
    r, rw = r[moving], rw[moving]
    if len(r) < 1000 or np.std(r) == 0 or np.std(rw) == 0:
        return None
    c = np.cov(rw, r)
    return YawCheck(
        corr=float(c[0, 1] / math.sqrt(c[0, 0] * c[1, 1])),
        offset=float(np.mean(r - rw)),
        scale_lo=float(c[0, 1] / c[0, 0]),
        scale_hi=float(c[1, 1] / c[0, 1]),
        seconds=0.01 * len(r),
    )


@dataclass
class LagCheck:
    """How much later a signal follows a reference, from the peak of their cross-correlation in
    the timing stage's band while moving with the brake released (positive: the signal is late)."""

    lag_s: float
    corr: float  #: the correlation at the peak
    halves: tuple[float, float]  #: the lag in each half of the moving time
    seconds: float  #: moving time compared

    @property
    def measured(self) -> bool:
        lo, hi = sorted(self.halves)
        return self.corr >= LAG_MIN_CORR and hi - lo <= LAG_AGREE_S


def _band(x: np.ndarray, rate_hz: float) -> np.ndarray:
    """The timing stage's band-pass, zero-phase (the whole log is at hand)."""
    from scipy import signal

    from canmass.core.timing import band_sos

    return signal.sosfiltfilt(band_sos(rate_hz), x)


def _peak_lag(
    x: np.ndarray, y: np.ndarray, idx: np.ndarray, lags: np.ndarray
) -> tuple[float, float]:
    """The lag (samples, parabolic between the best three) maximising corr(x[t + l], y[t])
    over ``idx``, with the timing stage's peak search (``lags``: -L..L)."""
    from canmass.core.timing import peak_lag

    yi = y[idx]
    sxy = np.array([np.dot(x[idx + lag], yi) for lag in lags])
    sxx = np.array([np.dot(x[idx + lag], x[idx + lag]) for lag in lags])
    return peak_lag(sxy, sxx, float(np.dot(yi, yi)))


def lag_check(
    late: tuple[np.ndarray, np.ndarray],
    ref: tuple[np.ndarray, np.ndarray],
    speed: tuple[np.ndarray, np.ndarray],
    brakes: Sequence[tuple[np.ndarray, np.ndarray]] = (),
    *,
    differentiate_ref: bool = False,
    rate_hz: float = 100.0,
) -> LagCheck | None:
    """The lag of ``late`` behind ``ref`` (each ``(t, value)``, t already corrected by declared
    delays); ``differentiate_ref`` compares with d(ref)/dt (the accelerometer with the speed).
    None when the log has less than ``LAG_MIN_S`` of moving time."""
    series = [late, ref, speed, *brakes]
    t0 = max(s[0][0] for s in series)
    t1 = min(s[0][-1] for s in series)
    if t1 - t0 < LAG_MIN_S:
        return None
    grid = np.arange(t0, t1, 1.0 / rate_hz)
    x = np.interp(grid, *late)
    y = np.interp(grid, *ref)
    if differentiate_ref:
        y = np.gradient(y, 1.0 / rate_hz)
    x, y = _band(x, rate_hz), _band(y, rate_hz)
    ok = np.interp(grid, *speed) >= YAW_CHECK_MIN_MPS
    for brake in brakes:
        ok &= np.interp(grid, *brake) < 0.5
    m = round(LAG_MAX_S * rate_hz)
    edge = max(m, int(2 * rate_hz))  # the band-pass's start-up at either end
    ok[:edge] = ok[-edge:] = False
    idx = np.flatnonzero(ok)
    if len(idx) < LAG_MIN_S * rate_hz:
        return None
    lags = np.arange(-m, m + 1)
    lag, corr = _peak_lag(x, y, idx, lags)
    half = len(idx) // 2
    h1, _ = _peak_lag(x, y, idx[:half], lags)
    h2, _ = _peak_lag(x, y, idx[half:], lags)
    return LagCheck(lag / rate_hz, corr, (h1 / rate_hz, h2 / rate_hz), len(idx) / rate_hz)


def timing_checks(
    cfg: Any, stats: dict[tuple[str, int], RoleStats]
) -> list[tuple[str, str, LagCheck]]:
    """(what, the role whose message is late, lag) for the force against the accelerometer and
    the accelerometer against d(vehicle_speed)/dt; the declared ``delay_s`` already applied."""
    from canmass.config import force_torque_role

    def series(role: str, i: int = 0) -> tuple[np.ndarray, np.ndarray] | None:
        s = _series(stats.get((role, i)))
        if s is None or len(s[0]) < 2:
            return None
        d = cfg.signals[role][i].delay_s
        return (s[0] - d, s[1]) if d else s

    speed, acc = series("vehicle_speed"), series("acceleration")
    if speed is None or acc is None:
        return []
    found = [series("brake", i) for i in range(len(cfg.signals.get("brake", ())))]
    brakes = [b for b in found if b is not None]
    out = []
    torque = force_torque_role(cfg.force_model)
    force = _force_series(cfg, series)
    if force is not None:
        lag = lag_check(force, acc, speed, brakes)
        if lag is not None:
            out.append((f"the force ({torque}) vs acceleration", torque, lag))
    lag = lag_check(acc, speed, speed, brakes, differentiate_ref=True)
    if lag is not None:
        out.append(("acceleration vs d(vehicle_speed)/dt", "acceleration", lag))
    return out


def _force_series(cfg: Any, series: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """The force model's tractive force (the chain's own, ``Regressor.tractive_force``) at the
    torque's frame times, the other roles held or interpolated there: its timing is the torque
    message's, its shape the force's (a gear change moves the force, not the clutch torque)."""
    from canmass.config import force_torque_role
    from canmass.core.regress import Regressor

    role = force_torque_role(cfg.force_model)
    tq, speed = series(role), series("vehicle_speed")
    if tq is None or speed is None:
        return None
    t = tq[0]
    reg = Regressor(cfg)
    roles = {role: tq[1]}
    gear_idx = None
    if cfg.force_model == "clutch_torque":
        gear = series("gear")
        if gear is None or not cfg.vehicle.gear_ratios:
            return None
        i = np.searchsorted(gear[0], t, side="right") - 1  # the gear held at each torque frame
        gear_idx, _ = reg.gear_index(np.where(i >= 0, np.rint(gear[1][np.maximum(i, 0)]), np.nan))
    elif cfg.force_model == "engine_power":
        omega = series("engine_speed")
        if omega is None:
            return None
        roles["engine_speed"] = np.interp(t, *omega)
    return t, reg.tractive_force(roles, np.interp(t, *speed), gear_idx)


@dataclass
class OverrunCheck:
    """The log's final estimate using the overrun rows and without them."""

    with_kg: float
    with_std_kg: float
    without_kg: float
    without_std_kg: float
    overrun_rows: int  #: rows the gate left out as overrun in the second replay
    model: str | None = None  #: the overrun efficiency model the first replay ended with
    coefficient: float = 0.0  #: its overrun column's coefficient (1/η − k)
    weight: float = 0.0  #: the weight the reported mass gives the other convention

    @property
    def z(self) -> float:
        s = math.hypot(self.with_std_kg, self.without_std_kg)
        return (self.with_kg - self.without_kg) / s if s > 0 else math.nan


def replay_checks(
    cfg: Any, db: Any, path: str
) -> tuple[OverrunCheck | None, tuple[float, float, float] | None, str | None]:
    """Replay the log with the overrun rows used and left out (``gate.exclude_overrun``), both
    fed from one read of it in ``feed_batches``' batches. Returns the comparison (None when
    the log has no overrun rows or either replay has no estimate) and what the replay with the
    overrun rows found of the torque signal's offset (``MassEstimator.torque_offset``; None:
    no column), and its line on the accelerometer's in-band noise (``Pipeline.inband_note``)."""
    from canmass.core.pipeline import FEED_BATCH, Pipeline
    from canmass.shell.logs import TolerantLog

    pipes = [
        Pipeline(replace(cfg, gate=replace(cfg.gate, exclude_overrun=ex)), db)
        for ex in (False, True)
    ]
    frames = iter(TolerantLog(path))
    while chunk := list(itertools.islice(frames, FEED_BATCH)):
        for pipe in pipes:
            pipe.feed(iter(chunk))
    a, b = (pipe.finish()[-1] for pipe in pipes)
    excluded = int(pipes[1].gate_stats["excluded_by"].get("overrun", 0))
    finite = all(math.isfinite(e.mass_kg) and math.isfinite(e.mass_std_kg) for e in (a, b))
    est = pipes[0].estimator
    offset = getattr(est, "torque_offset", None)
    inband = pipes[0].inband_note()
    if excluded == 0 or not finite:
        return None, offset, inband
    model = getattr(est, "overrun_model", None)
    coef = float(getattr(est, "overrun_coefficient", 0.0))
    weight = float(getattr(est, "overrun_weight", 0.0))
    over = OverrunCheck(
        a.mass_kg, a.mass_std_kg, b.mass_kg, b.mass_std_kg, excluded, model, coef, weight
    )
    return over, offset, inband


#: The other convention's weight from which ``canmass check`` mentions it.
OVERRUN_WEIGHT_SHOWN = 0.01
#: How ``canmass check`` names the overrun efficiency models of the estimator.
OVERRUN_WORDS = {
    "1/eta": "F = T·i/(η·r), the losses by the power flow",
    "eta": "F = T·i·η/r, a constant efficiency",
    "fitted": "fitted",
}
#: The ``estimator.overrun_model`` setting that fixes each convention of the estimator.
OVERRUN_SETTINGS = {"1/eta": "power_flow", "eta": "constant"}


def _print_overrun(o: OverrunCheck, cfg: Any) -> None:
    from canmass.core.estimator import other_convention

    setting = cfg.estimator.overrun_model
    if o.model is not None:
        k = 1.0 / cfg.vehicle.drivetrain_efficiency - o.coefficient
        words = OVERRUN_WORDS.get(o.model, o.model)
        print(f"overrun force: {words} (k = {k:.3f} times the force without losses)")
        other = other_convention(o.model)
        if other is not None and o.weight >= OVERRUN_WEIGHT_SHOWN:
            print(
                f"  not settled yet: the mass averages in {OVERRUN_WORDS[other]} "
                f"with weight {o.weight:.2f}"
            )
        elif other is not None:
            print(
                "  settled; if that is the ECU's convention, estimator.overrun_model: "
                f"{OVERRUN_SETTINGS[o.model]} uses it from the first row"
            )
    elif setting in OVERRUN_SETTINGS.values():
        fixed = next(m for m, v in OVERRUN_SETTINGS.items() if v == setting)
        print(f"overrun force: {OVERRUN_WORDS[fixed]} (estimator.overrun_model: {setting})")
    print(
        f"overrun rows ({o.overrun_rows}): mass {o.with_kg:.0f} ± "
        f"{o.with_std_kg:.0f} kg with them, {o.without_kg:.0f} ± {o.without_std_kg:.0f} kg "
        f"without (z = {o.z:+.1f})"
    )
    if abs(o.z) > OVERRUN_Z_WARN and not cfg.gate.exclude_overrun:
        hint = "gate.exclude_overrun: true"
        if setting != "learn":
            hint = "estimator.overrun_model: learn, or " + hint
        print(
            "warning: the overrun rows disagree with the rest: their losses may not follow "
            f"the model (or the ECU's drag torque is off); consider {hint}"
        )


#: A fitted torque offset this many of its stds from 0, with this weight, is called settled.
OFFSET_Z_SETTLED = 3.0
OFFSET_WEIGHT_SETTLED = 0.99


def _print_offset(found: tuple[float, float, float], cfg: Any) -> None:
    """The torque signal's offset the replay found and, once settled, the ``offset:`` that
    corrects it at the source (the estimator then starts from a right signal)."""
    from canmass.cli.replay import torque_offset_note
    from canmass.config import force_torque_role

    note = torque_offset_note(found)
    if not note:
        return
    print(note)
    value, std, weight = found
    if weight >= OFFSET_WEIGHT_SETTLED and abs(value) >= OFFSET_Z_SETTLED * std:
        role = force_torque_role(cfg.force_model)
        src = cfg.signals[role][0]
        print(
            f"  settled: the torque signal reads {abs(value):.1f} N·m "
            f"{'high' if value > 0 else 'low'}; signals.{role}.offset: "
            f"{src.offset - value:+.1f} (in N·m) corrects it at the source"
        )


def _print_lag(what: str, message: str, lag: LagCheck, declared: float) -> None:
    h1, h2 = lag.halves
    print(
        f"timing of {what} over {lag.seconds:.0f} s moving: peak correlation {lag.corr:.2f} at "
        f"{1000 * lag.lag_s:+.0f} ms (halves {1000 * h1:+.0f} / {1000 * h2:+.0f} ms)"
        + (f", after the declared delay_s {declared:g}" if declared else "")
    )
    if lag.measured and abs(lag.lag_s) > LAG_WARN_S:
        word = "late" if lag.lag_s > 0 else "early"
        print(
            f"warning: {message} arrives {1000 * abs(lag.lag_s):.0f} ms {word}: it biases the "
            f"mass in dynamic driving; give its signals delay_s: {declared + lag.lag_s:.3f}"
        )


def _print_yaw_check(y: YawCheck) -> None:
    lo, hi = sorted((y.scale_lo, y.scale_hi))
    print(
        f"yaw_rate vs the wheel speeds' (v_r - v_l)/track over {y.seconds:.0f} s moving: "
        f"correlation {y.corr:+.2f}, scale {lo:.2f}..{hi:.2f}, "
        f"yaw_rate - wheels {math.degrees(y.offset):+.2f} deg/s on average"
    )
    if y.corr < -0.3:
        print("warning: yaw_rate turns the other way than the wheels: wrong sign? (scale: -1)")
    elif y.corr > 0.3 and (hi < 0.5 or lo > 2.0):
        print("warning: yaw_rate's scale against the wheel speeds is far from 1: check unit/scale")
    if abs(y.offset) > YAW_OFFSET_WARN:
        print(
            f"warning: yaw_rate reads {math.degrees(y.offset):+.2f} deg/s off the wheel speeds: an "
            "offset the ESC does not compensate (or a left/right tyre-radius mismatch). The wind "
            "model learns an offset at standstills and while driving, but one above ~0.3 deg/s "
            "costs accuracy (README); with a raw gyro set estimator.wind_model: false"
        )


def main(args: argparse.Namespace) -> int:
    from canmass.config import ConfigError, load_config
    from canmass.core.decode import bind
    from canmass.core.pipeline import OPTIONAL_ROLES, used_roles
    from canmass.dbc import DbcError, load_config_dbc
    from canmass.shell.logs import LogError

    try:
        cfg = load_config(args.config)
    except ConfigError as e:
        for pr in e.problems:
            print(pr, file=sys.stderr if pr.severity == "error" else sys.stdout)
        return 2
    try:
        loaded = load_config_dbc(cfg)
    except DbcError as e:
        print(f"{cfg.path}:dbc: {e}", file=sys.stderr)
        return 2
    plan, problems = bind(cfg, loaded.db)
    problems = [*cfg.warnings, *problems]
    for w in loaded.warnings:  # already "FILE:LINE: ..." of the DBC
        print(w)
    problems.extend(vehicle_problems(cfg))
    problems.extend(timeout_problems(cfg, plan))
    errors = [p for p in problems if p.severity == "error"]
    for p in problems:
        if p.severity != "error":
            print(p)
    for p in errors:
        print(p, file=sys.stderr)
    if errors:
        return 2
    roles = used_roles(cfg)
    print(
        f"{cfg.path}: OK with {loaded.path} — force model {cfg.force_model}, "
        f"{len(plan.sources)} sources bound, inputs "
        + ", ".join(f"0x{i:X}" for i in sorted(plan.ids))
    )
    if not args.log:
        return 0

    try:
        log, stats, unknown = scan_log(args.log, plan)
    except LogError as e:
        print(f"canmass check: {e}", file=sys.stderr)
        return 2
    print(
        f"{args.log}: {log.stats.frames} frames, {unknown} not configured"
        + (f", {log.stats.malformed} malformed lines skipped" if log.stats.malformed else "")
        + (", log truncated" if log.stats.truncated else "")
    )
    for ex in log.stats.examples[:3]:
        print(f"  skipped {ex}")
    head = f"  {'role':<22}{'message.signal':<34}{'frames':>8}{'rate Hz':>9}{'bad':>6}  SI range"
    print(head)
    log_errors: list[str] = []
    for key in sorted(stats):
        st = stats[key]
        role = st.role + (f"[{st.source}]" if len(cfg.signals[st.role]) > 1 else "")
        bad = st.short + st.out_of_range
        rng = f"{st.lo:.4g} .. {st.hi:.4g}" if st.lo <= st.hi else "-"
        print(
            f"  {role:<22}{st.message + '.' + st.signal:<34}{st.frames:>8}"
            f"{st.rate_hz:>9.1f}{bad:>6}  {rng}"
        )
        used = st.role in roles
        if st.frames == 0:
            msg = f"{args.log}: {role}: no frames of {st.message} (0x{st.frame_id:X})"
            if not used:
                print(f"warning: {msg} (role not used by the chain)")
            elif st.role in OPTIONAL_ROLES:
                print(f"warning: {msg} (optional: {OPTIONAL_ROLES[st.role]})")
            else:
                log_errors.append(msg)
            continue
        if st.short:
            print(f"warning: {role}: {st.short} frames too short for {st.signal}")
        if st.out_of_range:
            print(f"warning: {role}: {st.out_of_range} values outside the DBC range (skipped)")
        lim = PLAUSIBLE.get(st.role)
        if lim and st.lo <= st.hi and (st.lo < lim[0] or st.hi > lim[1]):
            print(
                f"warning: {role}: values {st.lo:.4g}..{st.hi:.4g} (SI) outside the plausible "
                f"{lim[0]:g}..{lim[1]:g}: check unit/scale"
            )
        if used and st.rate_hz > 0 and cfg.timeout_s(st.role) < 1.5 / st.rate_hz:
            print(
                f"warning: {role}: arrives at {st.rate_hz:.1f} Hz; its timeout "
                f"{cfg.timeout_s(st.role):g} s makes it stale between frames"
            )
    corr = sign_check(stats)
    if corr is not None:
        print(f"accelerometer vs d(vehicle_speed)/dt: correlation {corr:+.2f}")
        if corr < -0.3:
            print("warning: acceleration falls when the car speeds up: wrong sign? (scale: -1)")
    yaw = yaw_check(stats, cfg.vehicle.track_width_m)
    if yaw is not None:
        _print_yaw_check(yaw)
    for what, role, lag in timing_checks(cfg, stats):
        src = cfg.signals[role][0]
        _print_lag(what, src.message, lag, src.delay_s)
    if sum(st.frames for st in stats.values()) == 0:
        print(f"{args.log}: no frame of any configured message", file=sys.stderr)
        return 2
    over, offset, inband = replay_checks(cfg, loaded.db, args.log)
    if inband is not None:
        print(inband)
    if over is not None:
        _print_overrun(over, cfg)
    if offset is not None:
        _print_offset(offset, cfg)
    for e in log_errors:
        print(e, file=sys.stderr)
    return 2 if log_errors else 0
