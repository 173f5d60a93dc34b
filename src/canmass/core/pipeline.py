"""The signal chain as one object: frames in (with their timestamps), mass estimates out.

decode → align (100 Hz, zero-order hold) → ring buffer → regress → filter → gate → downsample
(10 Hz) → estimator. ``canmass replay`` and the daemon both drive exactly this class; it does no
I/O and reads no clock: time is the frames' timestamps.

Per frame, ``feed`` does one dict lookup (unknown ids stop there) and two list appends; all
numeric work runs vectorised over the frames and ticks between two output boundaries.

Time handling: a frame older than the last aligned tick is applied at the next tick (counted as
``late``). A jump of more than ``gap_s`` backwards (``rewinds``) or forwards (``gaps``) ends the
current segment: the chain flushes, then restarts its filter and start-up exclusion at the new
time; the estimator keeps what it learned. Output boundaries inside a forward gap are reported
as ``STALE`` (at most ``max_gap_estimates`` of them; longer gaps skip the rest).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import cantools.database
import numpy as np

from canmass.config import WHEEL_ROLES, Config, ConfigError, force_torque_role
from canmass.core import filter as lowpass
from canmass.core import timing
from canmass.core.align import AlignState, add_group_samples, align
from canmass.core.decode import DecodePlan, MessagePlan, bind, decode_block
from canmass.core.gate import Gate, GateState
from canmass.core.inband import InbandNoise, replacement_std
from canmass.core.noise import MEASURED_NOISE_ROLES, NoiseMeter, column_noise_std, cycle_hold
from canmass.core.regress import (
    A_CAN_COLUMN,
    CH,
    EV_BRAKE,
    EV_GEAR_INVALID,
    EV_LOW_SPEED,
    EV_OPEN_CLUTCH,
    EV_STALE,
    Regressor,
    RegressState,
    torque_offset_on,
    wind_on,
)
from canmass.core.ringbuffer import RingBuffer
from canmass.core.types import Estimate, FrameLike, Status

#: Roles whose staleness or absence excludes no tick (NaN there instead), with what the chain
#: does without them (``canmass check`` says it); a stale yaw rate counts in ``ticks_yaw_stale``.
OPTIONAL_ROLES: dict[str, str] = {
    "ambient_temperature": "the config's environment is used",
    "ambient_pressure": "the config's environment is used",
    "yaw_rate": "the heading holds, so the wind model stays off",
}
STATE_VERSION = 1
#: Frames stamped beyond this (s, absolute) are dropped as ``bad_timestamp`` (ticks are int64).
MAX_TIMESTAMP_S = 1e12
#: Frames per ``Pipeline.feed`` call in :func:`feed_batches` (replay, demo, benchmarks).
FEED_BATCH = 4096
#: A gap in the data longer than this (or a rewind) counts as parked for the estimator: the
#: weather it learnt (the wind) may have changed meanwhile (``MassEstimator.note_stop``).
PARKED_GAP_S = 600.0


#: Vehicle constants that shape the regression rows (a state's rows carry them).
ROW_VEHICLE_KEYS = (
    "wheel_radius_m",
    "final_drive_ratio",
    "gear_ratios",
    "gear_inertia_kgm2",
    "rotating_inertia_kgm2",
    "drivetrain_efficiency",
    "frontal_area_m2",
    "pitch_gradient_deg_per_g",
)


def _dbc_signal(db: cantools.database.Database | None, message: str, signal: str) -> str:
    """How the DBC lays out and scales a signal (frame id, bits, factor, offset, unit)."""
    if db is None:
        return ""
    try:
        msg = db.get_message_by_name(message)
        sig = msg.get_signal_by_name(signal)
    except KeyError:
        return " (not in the DBC)"
    return (
        f" [0x{msg.frame_id:X} {sig.start}|{sig.length}@{sig.byte_order} "
        f"{'signed' if sig.is_signed else 'unsigned'} ×{float(sig.scale)!r} +{float(sig.offset)!r} "
        f"{sig.unit or ''}]"
    )


def row_model(cfg: Config, db: cantools.database.Database | None = None) -> dict[str, Any]:
    """The settings the estimator's rows are made with, by config key (JSON values): the force
    model, the vehicle constants in B and A, how each role's signal becomes SI (the config's
    source, scale, offset and unit, and with ``db`` the DBC's layout and factor of it), the
    default air and the overrun setting. A state saved under other values carries rows of
    another model. Not in it: what only selects rows (gate), the noise model and the delays
    (both checked on their own), limits, names."""
    veh = cfg.vehicle
    out: dict[str, Any] = {"force.model": cfg.force_model}
    for k in ROW_VEHICLE_KEYS:
        v = getattr(veh, k)
        out[f"vehicle.{k}"] = [float(x) for x in v] if isinstance(v, tuple) else float(v)
    for role, sources in sorted(cfg.signals.items()):
        out[f"signals.{role}"] = [
            f"{s.message}.{s.signal} ×{s.scale!r} +{s.offset!r} {s.unit or '(DBC unit)'}"
            + _dbc_signal(db, s.message, s.signal)
            for s in sources
        ]
    out["environment"] = [cfg.environment.air_temperature_k, cfg.environment.air_pressure_pa]
    out["estimator.overrun_model"] = cfg.estimator.overrun_model
    if torque_offset_on(cfg):  # the column (its prior is applied to the solution, not the rows)
        out["estimator.torque_offset_prior_nm"] = "> 0"
    out["rows_hz"] = float(cfg.rows_hz)
    return out


def _check_row_model(saved: Any, cfg: Config, db: cantools.database.Database | None) -> None:
    """ValueError naming the keys whose values differ from the state's (``row_model``). A state
    written before the row model was saved is taken as it comes, except under
    ``overrun_model: constant``, which did not exist then."""
    now = row_model(cfg, db)
    if saved is None:
        if now["estimator.overrun_model"] == "constant":
            raise ValueError(
                "pipeline state: made before estimator.overrun_model: constant existed"
            )
        return
    if not isinstance(saved, dict):
        raise ValueError("pipeline state: bad row model")
    changed = [k for k in sorted(set(now) | set(saved)) if saved.get(k) != now.get(k)]
    if changed:
        raise ValueError(
            "pipeline state: its rows were made with other settings of " + ", ".join(changed)
        )


@dataclass
class _Slot:
    """Pending frames of one configured message."""

    plan: MessagePlan
    cols: tuple[int, ...]  #: aligner column of each codec (-1: not used)
    group: int = 0  #: the aligner group of this message
    use: list[int] | None = None  #: codecs in use (None: all)
    delay: float = 0.0  #: the message's declared signal delay (``delay_s``), s
    ts: list[float] = field(default_factory=list)
    data: list[Any] = field(default_factory=list)
    frames: int = 0
    short: int = 0
    out_of_range: int = 0
    failed: int = 0
    first_ts: float = math.inf
    last_ts: float = -math.inf


def used_roles(cfg: Config) -> list[str]:
    """The roles the chain reads: the force model's, the gate's, and ambient ones."""
    from canmass.config import FORCE_MODELS

    roles = set(FORCE_MODELS[cfg.force_model]) | {"vehicle_speed", "acceleration"}
    for r in ("gear", "brake", "ambient_temperature", "ambient_pressure"):
        if cfg.has(r):
            roles.add(r)
    if all(cfg.has(w) for w in WHEEL_ROLES):
        roles.update(WHEEL_ROLES)
    if wind_on(cfg):
        roles.add("yaw_rate")
    return sorted(r for r in roles if cfg.has(r))


class Pipeline:
    """The core chain for one config + DBC; see the module docstring."""

    def __init__(
        self,
        cfg: Config,
        db: cantools.database.Database,
        *,
        method: str | None = None,
        gap_s: float = 1.0,
        max_gap_estimates: int = 60,
        estimator: Any = None,
    ) -> None:
        plan, problems = bind(cfg, db)
        errors = [p for p in problems if p.severity == "error"]
        if errors:
            raise ConfigError(errors)
        self.cfg = cfg
        self.db = db
        self.plan: DecodePlan = plan
        self.warnings = [p for p in problems if p.severity != "error"]
        self.gap_s = float(gap_s)
        self.max_gap_estimates = int(max_gap_estimates)
        self.period = cfg.output.period_s
        self.rate = cfg.rate_hz

        roles = used_roles(cfg)
        self.roles = roles
        # columns grouped by message (contiguous), in codec order
        keys = [c.key for mp in plan.messages.values() for c in mp.codecs if c.key[0] in roles]
        self._col = {key: j for j, key in enumerate(keys)}
        self._keys = keys
        timeouts = np.array([cfg.timeout_s(r) for r, _ in keys])
        self._required = np.array([r not in OPTIONAL_ROLES for r, _ in keys])
        self._slots: dict[int, _Slot] = {}
        groups: list[list[int]] = []
        for fid, mp in plan.messages.items():
            cols = tuple(self._col.get(c.key, -1) for c in mp.codecs)
            if any(c >= 0 for c in cols):
                use = [j for j, col in enumerate(cols) if col >= 0]
                role, i = mp.codecs[use[0]].key
                self._slots[fid] = _Slot(
                    mp,
                    cols,
                    group=len(groups),
                    use=None if len(use) == len(cols) else use,
                    delay=cfg.signals[role][i].delay_s,
                )
                groups.append([c for c in cols if c >= 0])
        self._align = AlignState(self.rate, timeouts, groups)
        self._col_delay = np.zeros(len(keys))
        self._lag = 0.0
        self._refresh_delays()
        # the force's message: its lag against the accelerometer is learnt (core.timing)
        torque = cfg.signals[force_torque_role(cfg.force_model)][0]
        self._force_fid: int | None = None
        self._declared_force = torque.delay_s
        #: the message whose delay is learnt (None: ``learn_delay`` off)
        self.force_message: str | None = None
        if cfg.estimator.learn_delay:
            msg = torque.message
            self._force_fid = next(
                (fid for fid, sl in self._slots.items() if sl.plan.name == msg), None
            )
            self.force_message = msg if self._force_fid is not None else None
        self._timing = timing.LagState(self.rate) if self._force_fid is not None else None
        #: the force's delay learnt from the data (s; None: not learnt, the declared one holds)
        self.learnt_delay_s: float | None = None
        self.learnt_at: float | None = None  #: data time it was learnt
        self._timing_next = 0
        self.ids = frozenset(self._slots)
        #: id -> (pending timestamps, pending payloads, extended?): the per-frame lookup
        self._hot = {fid: (sl.ts, sl.data, sl.plan.extended) for fid, sl in self._slots.items()}

        self.sos = lowpass.design(cfg.filter, self.rate)
        self._gains = lowpass.noise_gains(self.sos, self.rate)
        # online noise measurement: (slot id, value column) -> meter index, per measured role
        self._noise_roles = [
            r for r in MEASURED_NOISE_ROLES if (r, 0) in self._col and cfg.noise(r) > 0
        ]
        self.noise = NoiseMeter([cfg.noise(r) for r in self._noise_roles], rate_hz=self.rate)
        self._noise_taps: dict[int, list[tuple[int, int]]] = {}
        # the zero-order hold of each noisy role's samples on the grid, from its message's DBC
        # cycle time until the meter has measured it (canmass.core.noise, "Hold"); a role
        # without noise needs none
        self.hold_dbc: dict[str, float] = {}
        for jm, role in enumerate(self._noise_roles):
            col = self._col[(role, 0)]
            for fid, sl in self._slots.items():
                members = groups[sl.group]  # the aligner columns of the slot's decoded values
                if col in members:
                    self._noise_taps.setdefault(fid, []).append((members.index(col), jm))
                    if sl.plan.cycle_time_s:
                        self.hold_dbc[role] = cycle_hold(sl.plan.cycle_time_s, self.rate)
        self.noise_std = column_noise_std(cfg, self._gains, hold=self.hold_dbc)
        #: the accelerometer's in-band noise from the rows (None: ``inband_noise`` off)
        self.inband: InbandNoise | None = None
        if cfg.estimator.inband_noise and cfg.noise("acceleration") > 0:
            lag = 1.0 / cfg.filter.cutoff_hz
            self.inband = InbandNoise(len(self.noise_std) - 1, lag, self.rate, A_CAN_COLUMN)
        #: the in-band std used in place of the meter's, and the meter's (None: not replaced)
        self.inband_used: tuple[float, float] | None = None
        #: the in-band std a saved state used, until the rows here measure it (None: none)
        self._inband_restored: float | None = None
        self._regress = Regressor(cfg)
        self._rstate = RegressState()
        self._fstate = lowpass.FilterState(self.sos, 9)
        veh = cfg.vehicle
        self._gate = Gate(
            cfg.gate,
            self.rate,
            cfg.rows_hz,
            driven_axle=veh.driven_axle,
            track_width_m=veh.track_width_m,
            wheels=all(w in roles for w in WHEEL_ROLES),
            force_model=cfg.force_model,
        )
        self._gstate = GateState()
        width = len(keys)
        self._ring = RingBuffer(int(self.rate * 30), 2 + 2 * width)
        self.chunk = int(self.rate * 10)
        self.method = method or cfg.estimator.method
        if estimator is None:
            from canmass.core.estimator import make_estimator

            estimator = make_estimator(cfg, self.noise_std, self.method)
        self.estimator = estimator
        self._attach_estimator()

        self.counters: dict[str, int] = {
            "frames": 0,
            "decoded": 0,
            "unknown_id": 0,
            "short_dlc": 0,
            "remote": 0,
            "error": 0,
            "wrong_format": 0,
            "out_of_range": 0,
            "decode_failed": 0,
            "late": 0,
            "bad_timestamp": 0,
            "gaps": 0,
            "rewinds": 0,
            "ticks": 0,
            "ticks_stale": 0,
            "ticks_yaw_stale": 0,
            "rows": 0,
            "rows_used": 0,
        }
        self._last_ts = -math.inf
        self._next_boundary = math.inf
        self._k_next: int | None = None  # next tick to align (None: no segment yet)
        self._pending = 0
        self._max_pending = 50_000
        self.last_data_ts: float | None = None
        self.first_data_ts: float | None = None

    # ---------------------------------------------------------------- interface

    def can_filters(self) -> list[dict]:
        """python-can ``can_filters`` admitting exactly the configured input ids."""
        out = []
        for fid, slot in sorted(self._slots.items()):
            ext = slot.plan.extended
            mask = 0x1FFFFFFF if ext else 0x7FF
            out.append({"can_id": fid, "can_mask": mask, "extended": ext})
        return out

    def feed(self, msgs: Iterable[FrameLike]) -> list[Estimate]:
        """Consume frames; return one estimate per output boundary of data time crossed."""
        out: list[Estimate] = []
        hot = self._hot
        c = self.counters
        last = self._last_ts
        nb = self._next_boundary
        gap = self.gap_s
        pend = self._pending
        maxp = self._max_pending
        n_frames = n_unknown = 0
        for m in msgs:
            n_frames += 1
            h = hot.get(m.arbitration_id)
            if h is None:
                if m.is_error_frame:
                    c["error"] += 1
                else:
                    n_unknown += 1
                continue
            if (
                m.is_error_frame or m.is_remote_frame or m.is_extended_id is not h[2]
            ) and self._reject(m, h[2]):
                continue
            ts = m.timestamp
            # written so that a NaN timestamp also takes the rare path
            if not (ts < nb and ts - last <= gap and last - ts <= gap):
                self._last_ts = last
                self._pending = pend
                keep = self._time_event(ts, out)
                nb = self._next_boundary
                last = self._last_ts
                pend = self._pending
                if not keep:
                    continue
            if ts > last:
                last = ts
            h[0].append(ts)
            h[1].append(m.data)
            pend += 1
            if pend >= maxp:
                self._last_ts = last
                self._advance(self._tick_ceil(last - self._lag))
                pend = 0
        self._last_ts = last
        self._pending = pend
        c["frames"] += n_frames
        c["unknown_id"] += n_unknown
        if last > -math.inf:
            self.last_data_ts = last
        return out

    def _reject(self, m: FrameLike, extended: bool) -> bool:
        """The rare path of ``feed`` for a configured id: count and drop error, remote and
        wrong-format frames (True). An ``is_extended_id`` of the right truth value that is not a
        ``bool`` (``numpy.bool_``, 0/1 from a custom reader) is not a reject (False): the frame
        takes the normal path, timestamp checks included."""
        c = self.counters
        if m.is_error_frame:
            c["error"] += 1
        elif m.is_remote_frame:
            c["remote"] += 1
        elif bool(m.is_extended_id) != extended:
            c["wrong_format"] += 1
        else:
            return False
        return True

    def poll(self, now: float) -> Estimate:
        """The estimate at ``now`` (frames' time base); ``STALE`` when inputs timed out."""
        if not abs(now) < MAX_TIMESTAMP_S:
            now = self.last_data_ts if self.last_data_ts is not None else 0.0
        if self._k_next is not None and self._last_ts > -math.inf:
            self._advance(self._tick_ceil(min(now, self._last_ts) - self._lag))
        est = self.estimator.estimate(now)
        if self._k_next is not None and self._stale_at(now):
            return Estimate(now, est.mass_kg, est.mass_std_kg, Status.STALE, est.updates)
        return est

    def finish(self) -> list[Estimate]:
        """End of data: flush every buffer; return the final estimate (at the last data time)."""
        if self._k_next is None:
            return [
                self.estimator.estimate(0.0 if self.last_data_ts is None else self.last_data_ts)
            ]
        self._end_segment()
        flush = getattr(self.estimator, "flush", None)
        if callable(flush):
            flush()
        return [self.estimator.estimate(self._last_ts)]

    def state_dict(self) -> dict:
        """What a restart should keep: the estimator's state (its prior for the next run), the
        heading and yaw-rate offset (the wind columns of its rows are in that heading's frame; a
        parked car does not turn, so the heading carries on), and the gate's tyre scales (used
        until 2 min of calm driving have relearnt them: a changed wheel costs no more than
        without them), and the accelerometer's in-band std where it replaced the meter's (used
        until the rows of the next run measure it)."""
        r = self._rstate
        g = self._gstate
        return {
            "version": STATE_VERSION,
            "estimator": self.estimator.to_dict(),
            "heading": {"psi": r.heading, "yaw_offset": r.yaw_offset, "sums": list(r.offset_sums)},
            "tyres": {"scale": [float(x) for x in g.tyre_scale], "lr": float(g.tyre_lr)},
            "timing": {"learnt_delay_s": self.learnt_delay_s, "declared_s": self._declared_force},
            "inband": {"std": self.inband_used[0] if self.inband_used else None},
            "row_model": row_model(self.cfg, self.db),
        }

    def load_state(self, d: dict) -> None:
        """Resume the estimator from ``state_dict()``; raise ``ValueError`` if incompatible."""
        if not isinstance(d, dict) or d.get("version") != STATE_VERSION or "estimator" not in d:
            raise ValueError("pipeline state: unknown version or layout")
        heading = None
        h = d.get("heading")  # absent in states written before the wind model
        if h is not None:
            try:
                sums = tuple(float(x) for x in h["sums"])
                heading = (float(h["psi"]), float(h["yaw_offset"]), sums)
            except (KeyError, TypeError, ValueError):
                raise ValueError("pipeline state: bad heading") from None
            finite = all(math.isfinite(x) for x in (*heading[:2], *sums))
            if len(sums) != len(RegressState.offset_sums) or not finite:
                raise ValueError("pipeline state: bad heading")
        _check_row_model(d.get("row_model"), self.cfg, self.db)
        tyres = _tyres_from_state(d.get("tyres"))  # absent in states before tyre learning
        learnt = _delay_from_state(d.get("timing"))
        inband = _inband_from_state(d.get("inband"))  # absent in states before it
        est_cls = type(self.estimator)
        from canmass.core.estimator import extra_column_settings

        from_dict = getattr(est_cls, "from_dict", None)
        if not callable(from_dict):
            raise ValueError(f"{est_cls.__name__} cannot restore a state")
        veh = self.cfg.vehicle
        self.estimator = from_dict(
            d["estimator"],
            self.cfg.estimator,
            mass_min_kg=veh.mass_min_kg,
            mass_max_kg=veh.mass_max_kg,
            noise_std=self.noise_std,
            mass_prior_kg=veh.mass_prior_kg,
            rows_hz=self.cfg.rows_hz,
            **extra_column_settings(self.cfg, len(self.noise_std) - 1),
        )
        if heading is not None:
            self._rstate.heading, self._rstate.yaw_offset, self._rstate.offset_sums = heading
        if tyres is not None:
            self._gstate.tyre_scale, self._gstate.tyre_lr = tyres
        if self.inband is not None:
            self._inband_restored = inband
        self._attach_estimator()
        if learnt is not None and learnt[1] == self._declared_force:
            # learnt on top of the delay declared then; a config that now declares another one
            # (the user took the learnt value over, or changed it) makes it void
            self.set_learnt_delay(learnt[0])

    def _attach_estimator(self) -> None:
        """Connect the estimator's optional hooks: the noise meter and standstill notices."""
        if hasattr(self.estimator, "noise_source"):
            self.estimator.noise_source = self.measured_noise_std
        self._note_stop = getattr(self.estimator, "note_stop", None)

    def measured_noise_std(self, t: float) -> list[float] | None:
        """Column noise stds with the raw stds measured up to data time ``t`` (None: none yet),
        the accelerometer's replaced by its in-band std where that is larger
        (:mod:`canmass.core.inband`; until the rows measure it, the one a restored state used)."""
        out = self._white_noise_std(t)
        if out is None or self.inband is None:
            return out
        col = A_CAN_COLUMN
        estimate = self.inband.estimate(t)
        if estimate is not None:
            self._inband_restored = None  # measured here from now on
        found = replacement_std(out[col], estimate) or self._inband_restored
        self.inband_used = None if found is None else (found, out[col])
        if found is not None:
            out[col] = found
        return out

    def _white_noise_std(self, t: float) -> list[float] | None:
        """Column noise stds from the raw stds measured up to ``t``, as white noise."""
        self.noise.advance(t)
        raw = {role: s for role, s in self.measured_raw_noise().items() if s is not None}
        if not raw:
            return None
        return column_noise_std(self.cfg, self._gains, raw, self.hold())

    def inband_note(self) -> str | None:
        """One line on the accelerometer's in-band noise at the end of the data for a person
        (replay's summary, ``canmass check``), or None before the rows measure it."""
        if self.inband is None or self.last_data_ts is None:
            return None
        found = self.inband.estimate(self.last_data_ts)
        white = self._white_noise_std(self.last_data_ts)
        if found is None or white is None:
            return None
        var, se, rows = found
        meter = white[A_CAN_COLUMN]
        std = math.sqrt(max(var, 0.0))
        se_std = se / (2.0 * max(std, meter))  # d(σ) = d(σ²)/(2σ)
        head = (
            f"accelerometer noise in the filter's band {std:.4f} ± {se_std:.4f} m/s² "
            f"(lagged instrument, {rows} rows) against {meter:.4f} from its sample-to-sample "
            "noise as white noise"
        )
        if replacement_std(meter, found) is not None:
            return head + f": {std / meter:.1f}× that, used for the TLS scaling"
        return head + ": not larger beyond 2 standard errors, the meter's is used"

    def measured_raw_noise(self) -> dict[str, float | None]:
        """The raw noise std measured so far per measured role (None: not enough samples)."""
        return {role: self.noise.std(jm) for jm, role in enumerate(self._noise_roles)}

    def hold(self) -> dict[str, float]:
        """Each noisy role's zero-order-hold factor: measured where the meter has it, else from
        the DBC cycle time (roles with neither: 1)."""
        out = dict(self.hold_dbc)
        for jm, role in enumerate(self._noise_roles):
            h = self.noise.hold(jm)
            if h is not None:
                out[role] = h
        return out

    def message_stats(self) -> dict[str, dict[str, float]]:
        """Per configured message: frames seen, short/out-of-range/failed counts, rate (Hz)."""
        out = {}
        for slot in self._slots.values():
            span = slot.last_ts - slot.first_ts
            rate = (slot.frames - 1) / span if slot.frames > 1 and span > 0 else 0.0
            out[slot.plan.name] = {
                "frames": slot.frames,
                "short_dlc": slot.short,
                "out_of_range": slot.out_of_range,
                "decode_failed": slot.failed,
                "rate_hz": rate,
            }
        return out

    @property
    def gate_stats(self) -> dict[str, Any]:
        g = self._gstate
        return {"rows": g.rows_seen, "rows_used": g.rows_used, "excluded_by": dict(g.excluded_by)}

    # ---------------------------------------------------------------- time

    def _tick_ceil(self, ts: float) -> int:
        """First tick index at or after ``ts`` (ticks strictly before ``ts`` are final)."""
        return math.ceil(ts * self.rate - 1e-9)

    def _boundary_after(self, ts: float) -> float:
        return (math.floor(ts / self.period + 1e-9) + 1) * self.period

    def _time_event(self, ts: float, out: list[Estimate]) -> bool:
        """Rare path of ``feed``: first frame, a boundary crossed, a gap or a rewind.

        Returns False when the frame must be dropped (a timestamp that is not a finite number).
        """
        if not abs(ts) < MAX_TIMESTAMP_S:  # NaN, inf, or beyond any clock
            self.counters["bad_timestamp"] += 1
            return False
        last = self._last_ts
        if self._k_next is None:
            self._start_segment(ts)
            return True
        if ts - last > self.gap_s or last - ts > self.gap_s:
            self._end_segment()
            if ts > last:
                self.counters["gaps"] += 1
                emitted = 0
                while self._next_boundary <= ts:
                    if emitted < self.max_gap_estimates:
                        out.append(self._boundary_estimate(self._next_boundary))
                        emitted += 1
                    else:
                        self._next_boundary = self._boundary_after(ts)
                        break
                    self._next_boundary += self.period
            else:
                self.counters["rewinds"] += 1
            self._start_segment(ts)
            return True
        self._advance(self._tick_ceil(ts - self._lag))
        while self._next_boundary <= ts:
            out.append(self._boundary_estimate(self._next_boundary))
            self._next_boundary += self.period
        return True

    def _start_segment(self, ts: float) -> None:
        k0 = self._tick_ceil(ts)
        self._k_next = k0
        self._align.reset()
        self.noise.break_chain()
        self._gstate.still_ticks = 0
        if self._note_stop is not None and self.first_data_ts is not None:
            # a gap: the vehicle may have been loaded meanwhile, and parked for a while
            parked = not abs(ts - self._last_ts) <= PARKED_GAP_S or ts < self._last_ts
            self._note_stop(ts, parked=parked)
        self._rstate.reset()
        self._fstate.reset()
        if self.inband is not None:
            self.inband.break_chain()
        if self._timing is not None:
            self._timing.restart()
        self._ring.clear()
        self._gstate.until = k0 - 1  # filter start sets the start-up window
        self._next_boundary = self._boundary_after(ts)
        self._last_ts = ts
        if self.first_data_ts is None:
            self.first_data_ts = ts

    def _end_segment(self) -> None:
        """Align everything seen (ticks up to the last frame, inclusive) and release the rows."""
        if self._k_next is None:
            return
        self._advance(math.floor(self._last_ts * self.rate + 1e-9) + 1)
        t, A, B = self._gate.flush(self._gstate)
        if self.inband is not None:
            self.inband.add_rows(t, A, B)
        self._update(t, A, B)

    def _stale_at(self, t: float) -> bool:
        newest = self._align.newest_ts()
        for slot in self._slots.values():
            if slot.ts:
                for c in slot.cols:
                    if c >= 0:
                        newest[c] = max(newest[c], slot.ts[-1] - slot.delay)
        age = t - newest - self._col_delay
        return bool(np.any(self._required & (age > self._align.timeouts_s + 1e-9)))

    def _boundary_estimate(self, t: float) -> Estimate:
        est = self.estimator.estimate(t)
        if self._stale_at(t):
            return Estimate(t, est.mass_kg, est.mass_std_kg, Status.STALE, est.updates)
        return est

    # ---------------------------------------------------------------- numeric work

    def _decode_pending(self) -> None:
        c = self.counters
        for slot in self._slots.values():
            if not slot.ts:
                continue
            ts, data = slot.ts, slot.data
            n = len(ts)
            slot.frames += n
            slot.first_ts = min(slot.first_ts, ts[0])
            slot.last_ts = max(slot.last_ts, ts[-1])
            blk = decode_block(slot.plan, ts, data)
            ts.clear()  # in place: the per-frame lookup holds these lists
            data.clear()
            slot.short += blk.short
            slot.out_of_range += blk.out_of_range
            slot.failed += blk.failed
            c["short_dlc"] += blk.short
            c["out_of_range"] += blk.out_of_range
            c["decode_failed"] += blk.failed
            c["decoded"] += n - blk.short
            use = slot.use
            vals = blk.values if use is None else blk.values[:, use]
            ok = blk.ok if use is None else blk.ok[:, use]
            if not ok.all():
                vals = np.where(ok, vals, np.nan)
            ts_al = blk.ts - slot.delay if slot.delay else blk.ts
            add_group_samples(self._align, slot.group, ts_al, vals)
            for c_val, jm in self._noise_taps.get(slot.plan.frame_id, ()):
                self.noise.add(jm, ts_al, vals[:, c_val])  # the grid's time: the hold's phase
        self._pending = 0

    def _advance(self, k_end: int) -> None:
        """Align ticks up to ``k_end`` (exclusive) and run the block stages over them."""
        if self._k_next is None:
            return
        self._decode_pending()
        while self._k_next < k_end:
            k1 = min(k_end, self._k_next + self.chunk)
            before = self._align.late
            blk = align(self._align, self._k_next, k1)
            self.counters["late"] += self._align.late - before
            self._k_next = k1
            self._ring.push(
                np.column_stack([blk.k.astype(np.float64), blk.t, blk.values, blk.fresh])
            )
            self._run_blocks()

    def _run_blocks(self) -> None:
        width = len(self._keys)
        while len(self._ring):
            rows = self._ring.pop(self.chunk)
            k = rows[:, 0].astype(np.int64)
            t = rows[:, 1]
            values = rows[:, 2 : 2 + width]
            fresh = rows[:, 2 + width :] != 0
            self._process(k, t, values, fresh)

    def _roles(self, values: np.ndarray, fresh: np.ndarray) -> tuple[dict, np.ndarray]:
        roles: dict[str, np.ndarray] = {}
        brake = None
        for (role, _), j in self._col.items():
            v = values[:, j]
            if role == "brake":
                on = np.where(np.isfinite(v), v != 0, False)
                brake = on if brake is None else (brake | on)
            elif role in OPTIONAL_ROLES:
                roles[role] = np.where(fresh[:, j], v, np.nan)
            else:
                roles[role] = v
        if brake is not None:
            roles["brake"] = brake.astype(np.float64)
        stale = np.any(~fresh[:, self._required], axis=1) if self._required.any() else None
        if stale is None:
            stale = np.zeros(len(values), bool)
        return roles, stale

    def _process(self, k: np.ndarray, t: np.ndarray, values: np.ndarray, fresh: np.ndarray) -> None:
        roles, stale = self._roles(values, fresh)
        self.counters["ticks"] += len(k)
        self.counters["ticks_stale"] += int(np.count_nonzero(stale))
        if "yaw_rate" in roles:
            self.counters["ticks_yaw_stale"] += int(np.count_nonzero(np.isnan(roles["yaw_rate"])))
        ch, ev = self._regress.run(self._rstate, roles, stale)
        if self._timing is not None and self.learnt_delay_s is None:
            self._learn_timing(t, roles["vehicle_speed"], ch, ev)
        if self._fstate.zi is None:
            good = np.flatnonzero((ev & 1) == 0)
            if len(good) == 0:
                filtered = ch  # nothing valid yet: excluded anyway (stale)
                self._gate.run(self._gstate, k, t, filtered, ev)
                return
            i0 = int(good[0])
            self._gstate.until = max(self._gstate.until, int(k[i0]) + self._gate.startup - 1)
            head = ch[:i0]
            filtered = np.concatenate([head, lowpass.run(self._fstate, ch[i0:])])
        else:
            filtered = lowpass.run(self._fstate, ch)
        if self._note_stop is not None:
            for ts in self._gate.standstills(self._gstate, t, filtered):
                self._note_stop(ts)
        if self.inband is not None:
            self.inband.push(t, filtered[:, CH["acc"]])
        tr, A, B = self._gate.run(self._gstate, k, t, filtered, ev)
        if self.inband is not None:
            self.inband.add_rows(tr, A, B)
        self._update(tr, A, B)

    def _learn_timing(self, t: np.ndarray, v: np.ndarray, ch: np.ndarray, ev: np.ndarray) -> None:
        """Accumulate the force/acceleration lag; align the force's message once it is learnt."""
        assert self._timing is not None
        bad = EV_STALE | EV_BRAKE | EV_OPEN_CLUTCH | EV_GEAR_INVALID | EV_LOW_SPEED
        ok = (np.abs(v) >= timing.MIN_SPEED_MPS) & ((ev & bad) == 0)
        timing.accumulate(self._timing, ch[:, CH["B"]], ch[:, CH["acc"]], ok)
        if self._timing.ticks < self._timing_next:
            return
        self._timing_next = self._timing.ticks + round(timing.CHECK_EVERY_S * self.rate)
        est = timing.estimate(self._timing)
        if est is not None and est.learnt:
            self.set_learnt_delay(est.lag_s, float(t[-1]) if len(t) else None)

    @property
    def force_delay_s(self) -> float | None:
        """The force message's delay relative to the others, declared plus learnt (what its
        ``delay_s`` would be to align it from the start; None: not learning)."""
        if self._force_fid is None:
            return None
        return self._declared_force + (self.learnt_delay_s or 0.0)

    def learnt_delay_note(self) -> str | None:
        """One line on the learnt delay for a person (replay's summary, the daemon's log), or
        None when none is learnt."""
        d = self.learnt_delay_s
        if d is None:
            return None
        when = " (restored)"
        if self.learnt_at is not None and self.first_data_ts is not None:
            when = f" after {self.learnt_at - self.first_data_ts:.0f} s"
        return (
            f"learnt{when}: {self.force_message} arrives {1000 * abs(d):.0f} ms "
            f"{'late' if d > 0 else 'early'} against the accelerometer; aligned from then on "
            f"(delay_s: {self.force_delay_s:.3f} aligns it from the start)"
        )

    def set_learnt_delay(self, delay_s: float, at: float | None = None) -> None:
        """Align the force's message by ``delay_s`` more than declared (learnt at data time
        ``at``, or restored from a saved state). No sample moves before the ticks already
        aligned: a late force (``delay_s`` > 0) delays every other message instead, an early
        one is delayed itself. Once per pipeline. The rows formed before stay in the estimator
        (forgetting them cost more in the restart than their misalignment); the saved state
        carries the delay, so the next start is aligned from its first row."""
        if self._force_fid is None or self.learnt_delay_s is not None:
            return
        for fid, slot in self._slots.items():
            if (fid == self._force_fid) == (delay_s < 0):
                slot.delay -= abs(delay_s)
        self._refresh_delays()
        self.learnt_delay_s = float(delay_s)
        self.learnt_at = at

    def _refresh_delays(self) -> None:
        """Per aligner column, its message's delay, and the lag the ticks wait: samples are
        aligned at (frame time − delay), so ticks wait for the latest signal and ages count
        from the frame times."""
        for sl in self._slots.values():
            self._col_delay[self._align.groups[sl.group]] = sl.delay
        self._lag = max(0.0, float(self._col_delay.max(initial=0.0)))

    def _update(self, t: np.ndarray, A: np.ndarray, B: np.ndarray) -> None:
        self.counters["rows"] = self._gstate.rows_seen
        self.counters["rows_used"] = self._gstate.rows_used
        if len(t):
            self.estimator.update(t, A, B)


def _inband_from_state(d: Any) -> float | None:
    """The saved in-band accelerometer std (None: none saved); ``ValueError`` when invalid."""
    if d is None:
        return None
    if not isinstance(d, dict):
        raise ValueError("pipeline state: bad inband std")
    if d.get("std") is None:
        return None
    try:
        std = float(d["std"])
    except (TypeError, ValueError):
        raise ValueError("pipeline state: bad inband std") from None
    if not (math.isfinite(std) and std > 0):
        raise ValueError("pipeline state: bad inband std")
    return std


def _delay_from_state(t: Any) -> tuple[float, float] | None:
    """The saved learnt delay and the declared one it was learnt on (None: none learnt);
    ``ValueError`` when implausible."""
    if t is None:
        return None
    if not isinstance(t, dict):
        raise ValueError("pipeline state: bad timing")
    v = t.get("learnt_delay_s")
    if v is None:
        return None
    try:
        d = float(v)
        declared = float(t.get("declared_s", 0.0))
    except (TypeError, ValueError):
        raise ValueError("pipeline state: bad timing") from None
    if not (abs(d) <= timing.MAX_LAG_S and math.isfinite(declared)):
        raise ValueError("pipeline state: bad timing")
    return d, declared


def _tyres_from_state(t: Any) -> tuple[np.ndarray, float] | None:
    """The saved tyre scales and left/right mismatch; ``ValueError`` when implausible."""
    if t is None:
        return None
    try:
        scale = np.array([float(x) for x in t["scale"]])
        lr = float(t["lr"])
    except (KeyError, TypeError, ValueError):
        raise ValueError("pipeline state: bad tyres") from None
    if scale.shape != (4,) or not np.all((scale > 0.5) & (scale < 1.5)) or not abs(lr) < 0.5:
        raise ValueError("pipeline state: bad tyres")
    return scale, lr


def feed_batches(
    pipe: Pipeline,
    frames: Iterable[FrameLike],
    batch: int | None = None,
    after_batch: Callable[[], None] | None = None,
) -> Iterator[Estimate]:
    """Feed ``frames`` (any iterable, consumed lazily) to ``pipe`` in calls of ``batch`` frames
    (default ``FEED_BATCH``) and yield every estimate; ``after_batch()`` runs after each full
    batch (a progress bar). The caller calls ``pipe.finish()``: replay, demo and the benchmarks
    share this loop, so they see the same estimates for the same log."""
    if batch is None:
        batch = FEED_BATCH
    it = iter(frames)
    while True:
        before = pipe.counters["frames"]
        yield from pipe.feed(itertools.islice(it, batch))
        if pipe.counters["frames"] - before < batch:
            return
        if after_batch is not None:
            after_batch()
