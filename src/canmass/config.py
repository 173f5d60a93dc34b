"""The vehicle description: a YAML file that maps CAN signals to roles and names the vehicle.

``load_config(path)`` reads and validates the YAML (not the DBC: see ``canmass.dbc`` and
``canmass check``) and returns a frozen ``Config``. Every problem is reported as a ``Problem``
``FILE:KEY: reason``; ``load_config`` raises ``ConfigError`` carrying all of them at once, so a user
fixes a file in one round. All numbers inside a ``Config`` are SI; keys carry their unit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from canmass import units

#: Roles and the SI unit each one's value has after conversion.
ROLE_UNITS: dict[str, str] = {
    "clutch_torque": "N*m",
    "engine_torque": "N*m",
    "engine_speed": "rad/s",
    "motor_torque": "N*m",
    "vehicle_speed": "m/s",
    "acceleration": "m/s^2",
    "wheel_speed_fl": "m/s",
    "wheel_speed_fr": "m/s",
    "wheel_speed_rl": "m/s",
    "wheel_speed_rr": "m/s",
    "gear": "1",
    "brake": "1",
    "ambient_temperature": "K",
    "ambient_pressure": "Pa",
    "yaw_rate": "rad/s",
}
WHEEL_ROLES = ("wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr")
#: Roles that may be given as a list of sources (any non-zero source means "on").
LIST_ROLES = frozenset({"brake"})

FORCE_MODELS: dict[str, tuple[str, ...]] = {
    "clutch_torque": ("clutch_torque", "gear", "vehicle_speed", "acceleration"),
    "engine_power": ("engine_torque", "engine_speed", "vehicle_speed", "acceleration"),
    "motor_torque": ("motor_torque", "vehicle_speed", "acceleration"),
}
ESTIMATORS = ("tls", "rls")
#: ``estimator.overrun_model``: the overrun (engine braking) force learnt from the data, the
#: losses by the power flow (F = T·i/(η·r) on overrun) or a constant efficiency (F = T·i·η/r)
OVERRUN_MODEL_CHOICES = ("learn", "power_flow", "constant")


def force_torque_role(model: str) -> str:
    """The torque role of a force model (``FORCE_MODELS``): the signal whose timing is the
    force's."""
    return next(r for r in FORCE_MODELS[model] if r.endswith("_torque"))


DRIVEN_AXLES = ("front", "rear", "all")

DEFAULT_TIMEOUT_S = 0.5
#: Default 1-sigma sensor noise per role, SI units (raw, before the low-pass filter).
DEFAULT_NOISE_STD: dict[str, float] = {
    "clutch_torque": 5.0,
    "engine_torque": 5.0,
    "motor_torque": 5.0,
    "engine_speed": 1.0,
    "vehicle_speed": 0.05,
    "acceleration": 0.05,
    "wheel_speed": 0.05,
    "yaw_rate": 0.005,
}

G = 9.80665
R_DRY_AIR = 287.1  # J/(kg K), eq. 15


class Problem:
    """One finding about a config or DBC file: ``FILE:KEY: reason``."""

    __slots__ = ("file", "key", "reason", "severity")

    def __init__(self, file: str | Path, key: str, reason: str, severity: str = "error") -> None:
        self.file = str(file)
        self.key = key
        self.reason = reason
        self.severity = severity

    def __str__(self) -> str:
        tag = "" if self.severity == "error" else f"{self.severity}: "
        return f"{self.file}:{self.key}: {tag}{self.reason}"

    __repr__ = __str__


class ConfigError(Exception):
    """A config (or its DBC) is unusable; ``problems`` lists every error found."""

    def __init__(self, problems: list[Problem]) -> None:
        self.problems = problems
        super().__init__("\n".join(str(p) for p in problems))


@dataclass(frozen=True)
class SignalSource:
    """Where a role's value comes from and how it becomes SI.

    ``si = (decoded * scale + offset) * factor + shift`` where ``factor``/``shift`` come from
    ``unit`` (the DBC's unit when the config gives none; resolved against the DBC by
    ``canmass.core.decode.bind``).
    """

    role: str
    message: str
    signal: str
    scale: float = 1.0
    offset: float = 0.0
    unit: str | None = None
    #: How late the signal is, s: a frame sent at ``t`` carries the quantity at ``t - delay_s``
    #: (an ECU's filtering or computation; negative: it leads). The chain aligns it back.
    delay_s: float = 0.0


#: Largest |delay_s| a signal source may declare, s.
MAX_SIGNAL_DELAY_S = 1.0


@dataclass(frozen=True)
class Vehicle:
    frontal_area_m2: float
    wheel_radius_m: float
    drivetrain_efficiency: float
    mass_min_kg: float
    mass_max_kg: float
    final_drive_ratio: float = 1.0
    gear_ratios: tuple[float, ...] = ()
    gear_inertia_kgm2: tuple[float, ...] = ()  #: J_red,i reduced to the wheel, per gear
    rotating_inertia_kgm2: float = 0.0  #: wheels etc. when no per-gear list applies
    driven_axle: str = "all"
    track_width_m: float = 1.6
    mass_prior_kg: float | None = None
    name: str = ""
    #: Body pitch per longitudinal acceleration, deg per g (+: the nose rises when accelerating
    #: and dives when braking). A body-mounted accelerometer tilts with it and reads
    #: ``a + g·sin(α + θ)``, θ = radians(k)·a/g, i.e. ``radians(k)·a`` too much (1.7 % per °/g).
    pitch_gradient_deg_per_g: float = 0.0


@dataclass(frozen=True)
class Environment:
    air_temperature_k: float = 293.15
    air_pressure_pa: float = 101_300.0


@dataclass(frozen=True)
class FilterSettings:
    """The paper's low-pass (IV-B): Butterworth, 1 Hz pass, 10 Hz stop, 3rd order."""

    order: int = 3
    cutoff_hz: float = 1.0
    stopband_hz: float = 10.0


@dataclass(frozen=True)
class GateSettings:
    """Driving-state observer thresholds (IV-C) plus the extensions of the design notes."""

    v_min_mps: float = 3.0
    a_min_mps2: float = 0.05
    slip_max: float = 0.05
    lat_accel_max_mps2: float = 0.6
    #: excluded events are extended by this: the default filter's settling time to 1 % of a step
    dilate_s: float = 1.5
    startup_s: float = 2.0  #: rows ignored after the start of data or a gap
    #: extra exclusion before and after a gear change (s). 0 by default: B is formed per tick
    #: from the reported gear's ratio and inertia before the filter, so a shift does not break
    #: the per-tick model; an open clutch (gear 0) is excluded as its own event. Raise it for a
    #: gear signal that is not in step with the engaged ratio (e.g. a dual-clutch handover
    #: reported late).
    shift_dilate_s: float = 0.0
    #: dilation after an open clutch (gear 0) or a gear change instead of ``dilate_s``. None
    #: (default): 0.3 s with the ``clutch_torque`` force model, whose signal is the torque
    #: through the clutch (zero while it is open, so the wheel force it gives is right then too,
    #: and B is formed per tick with the engaged gear's ratio): the filter carries no model error
    #: out of those ticks; ``dilate_s`` with the other force models, whose torque does not reach
    #: the wheels while the clutch is open (``canmass.core.gate.gear_dilate_s``)
    gear_dilate_s: float | None = None
    #: dilation of a cornering event instead of ``dilate_s``. 0 by default: the cornering test
    #: runs on the *filtered* wheel speeds, so when it passes a row the filter's tail of the
    #: curve is already in what it tested (the cornering force, ~m·a_y²/(C·g), is a few N at
    #: the limit); a settling dilation would only repeat it, and with noisy wheel speeds every
    #: noise spike above the limit would cost ``dilate_s`` of rows.
    corner_dilate_s: float = 0.0
    #: true: rows in overrun (engine braking, recuperation: the smoothed torque < 0) are not used.
    #: Their force rests on the losses' direction and size (F = T·i/(η·r) against T·i·η/r: 15 %
    #: of the force at η = 0.93) and on the ECU's drag-torque model; but they carry most of the
    #: deceleration, so leaving them out costs accuracy (see the README's "Overrun")
    exclude_overrun: bool = False


@dataclass(frozen=True)
class EstimatorSettings:
    method: str = "tls"
    batch_s: float = 5.0  #: rows are buffered this long (10 Hz rows) before outlier treatment
    forgetting: float = 1.0
    outlier_band_sigma: float = 2.5
    outlier_passes: int = 5
    excitation_max: float | None = None  #: eq. 20, scale-free: max relative mass std of a batch
    valid_rel_std: float = 0.01  #: VALID once mass_std_kg / mass_kg is below this
    min_updates: int = 4  #: batches before a solution is reported (VALID needs >= 15)
    load_change: bool = True
    #: with a ``yaw_rate`` role: model a steady wind of unknown speed and direction (two more
    #: columns, ``canmass.core.regress.wind_regressors``); off: the paper's model only
    wind_model: bool = True
    #: learn how late the force's message is against the accelerometer and align it once the
    #: evidence is strong (``canmass.core.timing``), on top of any declared ``delay_s``
    learn_delay: bool = True
    #: measure the accelerometer's noise in the filter's band from the rows (a lagged
    #: instrument, ``canmass.core.inband``) and use it for the TLS scaling where it is
    #: significantly larger than the sample-to-sample noise carried into the band as white noise
    inband_noise: bool = True
    #: the drivetrain's efficiency on overrun (OVERRUN_MODEL_CHOICES): ``learn`` tells from the
    #: data whether it is 1/η (the losses follow the power flow), η (a constant efficiency) or
    #: neither (fitted; ``canmass.core.estimator``, overrun models); ``power_flow`` and
    #: ``constant`` fix 1/η or η for a car whose ECU convention is known
    overrun_model: str = "learn"
    #: prior std (N·m) of a constant error of the torque signal (an ECU torque model's friction
    #: and pumping terms): the offset is fitted as one more column and held to 0 by this prior
    #: where the data cannot tell it (``canmass.core.estimator``, torque offset); 0: not fitted
    torque_offset_prior_nm: float = 10.0


@dataclass(frozen=True)
class OutputSettings:
    message: str = "MassEstimate"
    period_s: float = 1.0
    #: where the output message is defined when the vehicle DBC lacks it: ``opendbc:NAME`` or an
    #: absolute path (YAML: a path relative to the config, or ``canmass`` for the bundled
    #: canmass.dbc); None: the vehicle DBC (see ``canmass.dbc.load_config_dbc``)
    dbc: str | None = None
    #: the output message's frame id when the one in its DBC is taken on this bus (None: keep)
    frame_id: int | None = None


@dataclass(frozen=True)
class Config:
    path: Path  #: the YAML file (for messages)
    dbc: str  #: ``opendbc:NAME`` or an absolute path
    force_model: str
    signals: Mapping[
        str, tuple[SignalSource, ...]
    ]  #: role → its sources (one, or several for brake)
    vehicle: Vehicle
    environment: Environment = Environment()
    filter: FilterSettings = FilterSettings()
    gate: GateSettings = GateSettings()
    estimator: EstimatorSettings = EstimatorSettings()
    output: OutputSettings = OutputSettings()
    rate_hz: float = 100.0
    rows_hz: float = 10.0
    timeouts_s: Mapping[str, float] = field(default_factory=dict)
    noise_std: Mapping[str, float] = field(default_factory=dict)
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)
    warnings: tuple[Problem, ...] = field(default=(), repr=False, compare=False)

    def timeout_s(self, role: str) -> float:
        return float(self.timeouts_s.get(role, self.timeouts_s.get("default", DEFAULT_TIMEOUT_S)))

    def noise(self, role: str) -> float:
        key = "wheel_speed" if role.startswith("wheel_speed") else role
        return float(
            self.noise_std.get(role, self.noise_std.get(key, DEFAULT_NOISE_STD.get(key, 0.0)))
        )

    def has(self, role: str) -> bool:
        return role in self.signals


def default_config_path() -> Path:
    """The bundled default config (``config/canmass.yaml``, shipped in the package)."""
    return Path(str(resources.files("canmass") / "data" / "canmass.yaml"))


def default_dbc_path() -> Path:
    return Path(str(resources.files("canmass") / "data" / "canmass.dbc"))


# --------------------------------------------------------------------------------------------
# parsing


class _Reader:
    """Typed access to a YAML mapping that records problems instead of raising."""

    def __init__(self, file: Path) -> None:
        self.file = file
        self.problems: list[Problem] = []

    def err(self, key: str, reason: str, severity: str = "error") -> None:
        self.problems.append(Problem(self.file, key, reason, severity))

    def mapping(self, data: Any, key: str) -> dict[str, Any]:
        if data is None:
            return {}
        if not isinstance(data, Mapping):
            self.err(key, f"must be a mapping, got {type(data).__name__}")
            return {}
        return dict(data)

    def number(
        self,
        m: Mapping[str, Any],
        key: str,
        prefix: str,
        default: float | None = None,
        *,
        lo: float | None = None,
        hi: float | None = None,
        required: bool = False,
        open_lo: bool = False,
    ) -> float | None:
        full = f"{prefix}.{key}" if prefix else key
        if key not in m or m[key] is None:
            if required:
                self.err(full, "is required")
            return default
        v = m[key]
        if isinstance(v, bool) or not isinstance(v, int | float):
            self.err(full, f"must be a number, got {v!r}")
            return default
        v = float(v)
        if not math.isfinite(v):
            self.err(full, f"must be finite, got {v!r}")
            return default
        if lo is not None and (v < lo or (open_lo and v == lo)):
            self.err(full, f"must be {'>' if open_lo else '>='} {lo:g}, got {v:g}")
            return default
        if hi is not None and v > hi:
            self.err(full, f"must be <= {hi:g}, got {v:g}")
            return default
        return v

    def numbers(self, m: Mapping[str, Any], key: str, prefix: str) -> tuple[float, ...]:
        full = f"{prefix}.{key}"
        v = m.get(key)
        if v is None:
            return ()
        if not isinstance(v, list) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in v
        ):
            self.err(full, f"must be a list of numbers, got {v!r}")
            return ()
        return tuple(float(x) for x in v)

    def flag(self, m: Mapping[str, Any], key: str, prefix: str, default: bool) -> bool:
        """A true/false setting; anything else is an error naming the key."""
        v = m.get(key, default)
        if not isinstance(v, bool):
            self.err(f"{prefix}.{key}", f"must be true or false, got {v!r}")
            return default
        return v

    def choice(
        self, m: Mapping[str, Any], key: str, prefix: str, choices: tuple[str, ...], default: str
    ) -> str:
        full = f"{prefix}.{key}" if prefix else key
        v = m.get(key, default)
        if v not in choices:
            self.err(full, f"must be one of {', '.join(choices)}, got {v!r}")
            return default
        return str(v)

    def unknown_keys(self, m: Mapping[str, Any], prefix: str, known: set[str]) -> None:
        for k in m:
            if k not in known:
                self.err(f"{prefix}.{k}" if prefix else str(k), "unknown key (ignored)", "warning")


def _parse_source(r: _Reader, role: str, entry: Any, key: str) -> SignalSource | None:
    if not isinstance(entry, Mapping):
        r.err(key, "must be a mapping {message, signal, scale, offset, unit, delay_s}")
        return None
    r.unknown_keys(entry, key, {"message", "signal", "scale", "offset", "unit", "delay_s"})
    ok = True
    for k in ("message", "signal"):
        if not isinstance(entry.get(k), str) or not entry.get(k):
            r.err(f"{key}.{k}", "is required (a name in the DBC)")
            ok = False
    scale = r.number(entry, "scale", key, 1.0)
    offset = r.number(entry, "offset", key, 0.0)
    delay = r.number(entry, "delay_s", key, 0.0, lo=-MAX_SIGNAL_DELAY_S, hi=MAX_SIGNAL_DELAY_S)
    unit = entry.get("unit")
    if unit is not None:
        if not isinstance(unit, str):
            r.err(f"{key}.unit", f"must be a string, got {unit!r}")
            unit = None
        else:
            try:
                conv = units.conversion(unit)
            except KeyError as e:
                r.err(f"{key}.unit", str(e.args[0]))
                unit = None
            else:
                if conv.si_unit != ROLE_UNITS[role]:
                    r.err(
                        f"{key}.unit",
                        f"{unit!r} is {conv.si_unit}, role {role} needs {ROLE_UNITS[role]}",
                    )
                    unit = None
    if not ok:
        return None
    return SignalSource(
        role,
        entry["message"],
        entry["signal"],
        1.0 if scale is None else scale,
        0.0 if offset is None else offset,
        unit,
        0.0 if delay is None else delay,
    )


def _check_message_delays(r: _Reader, signals: Mapping[str, tuple[SignalSource, ...]]) -> None:
    """The signals of one message arrive in one frame: they must declare the same delay."""
    first: dict[str, tuple[str, float]] = {}
    for role, srcs in signals.items():
        for i, src in enumerate(srcs):
            key = f"signals.{role}" + (f"[{i}]" if len(srcs) > 1 else "")
            if src.message not in first:
                first[src.message] = (key, src.delay_s)
            elif first[src.message][1] != src.delay_s:
                other, d = first[src.message]
                r.err(
                    f"{key}.delay_s",
                    f"{src.delay_s:g} s, but {other} of the same message {src.message} has "
                    f"{d:g} s (the signals of one frame arrive together; give them one delay)",
                )


def parse_config(data: Any, path: Path) -> Config:
    """Validate a parsed YAML document; raise ``ConfigError`` with every problem found."""
    r = _Reader(path)
    top = r.mapping(data, "(top level)")
    known_top = {
        "dbc",
        "vehicle",
        "force",
        "signals",
        "environment",
        "filter",
        "gate",
        "estimator",
        "output",
        "timeouts_s",
        "noise_std",
        "rate_hz",
        "rows_hz",
        "name",
        "description",
    }
    r.unknown_keys(top, "", known_top)

    dbc = top.get("dbc")
    dbc_ref = ""
    if not isinstance(dbc, str) or not dbc:
        r.err("dbc", "is required: a DBC path relative to this file, or opendbc:NAME")
    elif dbc.startswith("opendbc:"):
        dbc_ref = dbc
    else:
        dbc_ref = str((path.parent / dbc).resolve())

    # force model
    force = top.get("force", {})
    if isinstance(force, str):
        force = {"model": force}
    force = r.mapping(force, "force")
    model = r.choice(force, "model", "force", tuple(FORCE_MODELS), "clutch_torque")

    # signals
    sig = r.mapping(top.get("signals"), "signals")
    signals: dict[str, tuple[SignalSource, ...]] = {}
    for role, entry in sig.items():
        key = f"signals.{role}"
        if role not in ROLE_UNITS:
            r.err(key, f"unknown role; known roles: {', '.join(ROLE_UNITS)}")
            continue
        entries = entry if isinstance(entry, list) else [entry]
        if isinstance(entry, list) and role not in LIST_ROLES:
            r.err(key, "only brake may list several sources")
            continue
        srcs = [
            _parse_source(r, role, e, f"{key}[{i}]" if isinstance(entry, list) else key)
            for i, e in enumerate(entries)
        ]
        if srcs and all(s is not None for s in srcs):
            signals[role] = tuple(s for s in srcs if s is not None)
    for role in FORCE_MODELS[model]:
        if role not in sig:
            r.err(f"signals.{role}", f"is required by force model {model}")
    _check_message_delays(r, signals)

    # vehicle
    v = r.mapping(top.get("vehicle"), "vehicle")
    r.unknown_keys(v, "vehicle", {f for f in Vehicle.__dataclass_fields__})
    p = "vehicle"
    area = r.number(v, "frontal_area_m2", p, 2.2, lo=0.3, hi=20.0, required=True)
    radius = r.number(v, "wheel_radius_m", p, 0.32, lo=0.1, hi=1.5, required=True)
    eta = r.number(v, "drivetrain_efficiency", p, 0.9, lo=0.3, hi=1.0, required=True)
    mmin = r.number(v, "mass_min_kg", p, 500.0, lo=50.0, hi=100_000.0, required=True)
    mmax = r.number(v, "mass_max_kg", p, 5000.0, lo=50.0, hi=100_000.0, required=True)
    if mmin is not None and mmax is not None and mmin >= mmax:
        r.err("vehicle.mass_max_kg", f"must exceed mass_min_kg ({mmin:g}), got {mmax:g}")
    prior = r.number(v, "mass_prior_kg", p, None, lo=50.0, hi=100_000.0)
    if prior is not None and mmin is not None and mmax is not None and not mmin <= prior <= mmax:
        r.err("vehicle.mass_prior_kg", f"{prior:g} lies outside mass_min_kg..mass_max_kg")
    final = r.number(
        v, "final_drive_ratio", p, 1.0, lo=0.1, hi=50.0, required=model == "clutch_torque"
    )
    ratios = r.numbers(v, "gear_ratios", p)
    inertia = r.numbers(v, "gear_inertia_kgm2", p)
    if model == "clutch_torque" and not ratios:
        r.err("vehicle.gear_ratios", "is required by force model clutch_torque")
    if any(x <= 0 for x in ratios):
        r.err("vehicle.gear_ratios", "must all be > 0")
    if inertia and len(inertia) != len(ratios):
        r.err(
            "vehicle.gear_inertia_kgm2",
            f"has {len(inertia)} entries, gear_ratios has {len(ratios)}",
        )
    if any(x < 0 for x in inertia):
        r.err("vehicle.gear_inertia_kgm2", "must all be >= 0")
    vehicle = Vehicle(
        frontal_area_m2=area or 2.2,
        wheel_radius_m=radius or 0.32,
        drivetrain_efficiency=eta or 0.9,
        mass_min_kg=mmin or 500.0,
        mass_max_kg=mmax or 5000.0,
        final_drive_ratio=final or 1.0,
        gear_ratios=ratios,
        gear_inertia_kgm2=inertia,
        rotating_inertia_kgm2=r.number(v, "rotating_inertia_kgm2", p, 0.0, lo=0.0) or 0.0,
        driven_axle=r.choice(v, "driven_axle", p, DRIVEN_AXLES, "all"),
        track_width_m=r.number(v, "track_width_m", p, 1.6, lo=0.5, hi=4.0) or 1.6,
        mass_prior_kg=prior,
        name=str(v.get("name", top.get("name", ""))),
        pitch_gradient_deg_per_g=r.number(v, "pitch_gradient_deg_per_g", p, 0.0, lo=-5.0, hi=5.0)
        or 0.0,
    )

    env_m = r.mapping(top.get("environment"), "environment")
    r.unknown_keys(env_m, "environment", set(Environment.__dataclass_fields__))
    env = Environment(
        air_temperature_k=r.number(
            env_m, "air_temperature_k", "environment", 293.15, lo=200.0, hi=350.0
        )
        or 293.15,
        air_pressure_pa=r.number(
            env_m, "air_pressure_pa", "environment", 101_300.0, lo=50_000.0, hi=120_000.0
        )
        or 101_300.0,
    )

    f_m = r.mapping(top.get("filter"), "filter")
    r.unknown_keys(f_m, "filter", set(FilterSettings.__dataclass_fields__))
    order = r.number(f_m, "order", "filter", 3, lo=1, hi=8)
    filt = FilterSettings(
        order=int(order or 3),
        cutoff_hz=r.number(f_m, "cutoff_hz", "filter", 1.0, lo=0.05, hi=20.0) or 1.0,
        stopband_hz=r.number(f_m, "stopband_hz", "filter", 10.0, lo=0.1, hi=50.0) or 10.0,
    )

    g_m = r.mapping(top.get("gate"), "gate")
    r.unknown_keys(g_m, "gate", set(GateSettings.__dataclass_fields__))
    gd = GateSettings()
    gate = GateSettings(
        **{
            k: r.number(g_m, k, "gate", getattr(gd, k), lo=0.0)
            for k in GateSettings.__dataclass_fields__
            if k not in ("exclude_overrun", "gear_dilate_s")
        },
        gear_dilate_s=r.number(g_m, "gear_dilate_s", "gate", None, lo=0.0),
        exclude_overrun=r.flag(g_m, "exclude_overrun", "gate", gd.exclude_overrun),
    )

    e_raw = top.get("estimator", {})
    if isinstance(e_raw, str):
        e_raw = {"method": e_raw}
    e_m = r.mapping(e_raw, "estimator")
    r.unknown_keys(
        e_m, "estimator", set(EstimatorSettings.__dataclass_fields__) | {"learn_overrun"}
    )
    if "learn_overrun" in e_m:
        r.err(
            "estimator.learn_overrun",
            "was replaced by estimator.overrun_model: learn | power_flow | constant "
            "(learn_overrun: true is learn, false is power_flow)",
        )
    ed = EstimatorSettings()
    est = EstimatorSettings(
        method=r.choice(e_m, "method", "estimator", ESTIMATORS, "tls"),
        batch_s=r.number(e_m, "batch_s", "estimator", ed.batch_s, lo=0.5, hi=600.0) or ed.batch_s,
        forgetting=r.number(
            e_m, "forgetting", "estimator", ed.forgetting, lo=0.5, hi=1.0, open_lo=True
        )
        or ed.forgetting,
        outlier_band_sigma=r.number(
            e_m, "outlier_band_sigma", "estimator", ed.outlier_band_sigma, lo=1.0, hi=10.0
        )
        or ed.outlier_band_sigma,
        outlier_passes=int(
            r.number(e_m, "outlier_passes", "estimator", ed.outlier_passes, lo=0, hi=50) or 0
        ),
        excitation_max=r.number(e_m, "excitation_max", "estimator", None, lo=0.0, open_lo=True),
        valid_rel_std=r.number(
            e_m, "valid_rel_std", "estimator", ed.valid_rel_std, lo=0.0, hi=1.0, open_lo=True
        )
        or ed.valid_rel_std,
        min_updates=int(r.number(e_m, "min_updates", "estimator", ed.min_updates, lo=1) or 1),
        load_change=r.flag(e_m, "load_change", "estimator", ed.load_change),
        wind_model=r.flag(e_m, "wind_model", "estimator", ed.wind_model),
        learn_delay=r.flag(e_m, "learn_delay", "estimator", ed.learn_delay),
        inband_noise=r.flag(e_m, "inband_noise", "estimator", ed.inband_noise),
        overrun_model=r.choice(
            e_m, "overrun_model", "estimator", OVERRUN_MODEL_CHOICES, ed.overrun_model
        ),
        torque_offset_prior_nm=float(
            r.number(
                e_m,
                "torque_offset_prior_nm",
                "estimator",
                ed.torque_offset_prior_nm,
                lo=0.0,
                hi=1000.0,
            )
        ),
    )

    o_m = r.mapping(top.get("output"), "output")
    r.unknown_keys(o_m, "output", set(OutputSettings.__dataclass_fields__))
    msg = o_m.get("message", "MassEstimate")
    if not isinstance(msg, str) or not msg:
        r.err("output.message", f"must be a message name, got {msg!r}")
        msg = "MassEstimate"
    out_dbc = o_m.get("dbc")
    if out_dbc is not None:
        if not isinstance(out_dbc, str) or not out_dbc:
            r.err("output.dbc", f"must be a DBC path, opendbc:NAME or 'canmass', got {out_dbc!r}")
            out_dbc = None
        elif out_dbc == "canmass":
            out_dbc = str(default_dbc_path())
        elif not out_dbc.startswith("opendbc:"):
            out_dbc = str((path.parent / out_dbc).resolve())
    out_id = o_m.get("frame_id")
    if out_id is not None and (
        isinstance(out_id, bool) or not isinstance(out_id, int) or not 0 <= out_id < 1 << 29
    ):
        r.err("output.frame_id", f"must be a CAN id (0 .. 0x1FFFFFFF), got {out_id!r}")
        out_id = None
    out = OutputSettings(
        message=msg,
        period_s=r.number(o_m, "period_s", "output", 1.0, lo=0.01, hi=3600.0, open_lo=True) or 1.0,
        dbc=out_dbc,
        frame_id=out_id,
    )

    timeouts: dict[str, float] = {}
    for k, val in r.mapping(top.get("timeouts_s"), "timeouts_s").items():
        if k != "default" and k not in ROLE_UNITS:
            r.err(f"timeouts_s.{k}", "unknown role")
            continue
        t = r.number({k: val}, k, "timeouts_s", None, lo=0.0, open_lo=True)
        if t is not None:
            timeouts[k] = t
    noise: dict[str, float] = {}
    for k, val in r.mapping(top.get("noise_std"), "noise_std").items():
        if k not in ROLE_UNITS and k != "wheel_speed":
            r.err(f"noise_std.{k}", "unknown role")
            continue
        n = r.number({k: val}, k, "noise_std", None, lo=0.0)
        if n is not None:
            noise[k] = n

    rate = r.number(top, "rate_hz", "", 100.0, lo=10.0, hi=1000.0) or 100.0
    rows = r.number(top, "rows_hz", "", 10.0, lo=1.0, hi=rate) or 10.0
    if abs(rate / rows - round(rate / rows)) > 1e-9:
        r.err("rows_hz", f"must divide rate_hz ({rate:g}) evenly, got {rows:g}")
    if filt.cutoff_hz >= rate / 2:
        r.err("filter.cutoff_hz", f"must be below the Nyquist frequency {rate / 2:g} Hz")

    errors = [pr for pr in r.problems if pr.severity == "error"]
    if errors:
        raise ConfigError(r.problems)
    cfg = Config(
        path=path,
        dbc=dbc_ref,
        force_model=model,
        signals=signals,
        vehicle=vehicle,
        environment=env,
        filter=filt,
        gate=gate,
        estimator=est,
        output=out,
        rate_hz=rate,
        rows_hz=rows,
        timeouts_s=timeouts,
        noise_std=noise,
        raw=top,
        warnings=tuple(r.problems),
    )
    return cfg


def load_config(path: str | Path | None = None) -> Config:
    """Read and validate a YAML config (the bundled default when ``path`` is None)."""
    p = Path(path) if path is not None else default_config_path()
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError([Problem(p, "(file)", "no such file")]) from None
    except OSError as e:
        raise ConfigError([Problem(p, "(file)", f"cannot read: {e.strerror or e}")]) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "(yaml)"
        reason = getattr(e, "problem", None) or str(e)
        raise ConfigError([Problem(p, where, f"invalid YAML: {reason}")]) from None
    return parse_config(data, p.resolve())
