"""Longitudinal vehicle physics of a simulated drive (the source of truth for the estimator).

The driver (``canmass.sim.profiles``) decides every 10 ms what acceleration he wants; the
powertrain turns it into a wheel force within its limits (power, engine drag, gear changes with
torque interruption, open-clutch coasting, braking). The vehicle is then integrated at 1 kHz with
the full force balance of eq. 11 plus what the estimator's model does not know:

    F_road − F_brake = m g f_r cos α + m g sin α + (m + m_rot) a + c_x ρ/2 A (v + w)|v + w|
                       + F_corner

(``driving_resistance`` is eq. 11 itself; the hot loop inlines it for speed) with wind ``w``
(steady wind along the heading plus gusts) and the cornering resistance
``F_corner = m a_y² / (c_α g)`` of the tyres' slip angles in bends. Because the loop integrates
``a`` from exactly this balance, every 1 kHz sample of the returned ``Drive`` satisfies it.

Drivetrain efficiency acts in the direction of the power flow: in traction the wheels receive
``η`` of the clutch power, in overrun (engine braking, regeneration) the clutch receives ``η`` of
the wheel power. The sensors (noise, quantisation, CAN timing) live in ``canmass.sim.canlog``.

Disturbances (``DriveSpec.disturbances``): a steady wind of 0–5 m/s from a random direction (its
along-road part changes in bends) plus Ornstein-Uhlenbeck gusts and a few discrete gusts; bends
with cornering resistance, lateral acceleration and the matching left/right wheel speeds; wheel
spin on hard accelerations in ``high`` (12 % of the drive force lost, 6–15 % slip); an
accelerometer mounting bias of ~0.02 m/s² and a residual yaw-rate offset of up to 0.1 °/s (an
ESC's compensated signal; the yaw rate itself is v·κ). Body pitch, quasi-static, when the
vehicle declares ``pitch_gradient_deg_per_g`` (default 0: none). Not modelled: pitch dynamics,
dynamic axle load transfer, speed-dependent rolling resistance, torque-converter slip, clutch
slip beyond launches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from canmass.config import R_DRY_AIR, Config, G
from canmass.sim.profiles import DriverProfile
from canmass.sim.road import DS_M, Road, curvature_ahead, make_road, make_wind

DT = 1e-3  #: integration step, s (1 kHz)
SUB = 10  #: integration steps per driver/powertrain decision (100 Hz)
#: Largest residual offset of the simulated yaw-rate sensor, rad/s (0.1 °/s).
YAW_BIAS_MAX = math.radians(0.1)
HORIZON_S = 1200.0  #: road and wind are drawn for at least this long (prefix-stable drives)
RPM = 2.0 * math.pi / 60.0  #: rad/s per rpm

# drive states recorded per 10 ms decision
DRIVE, SHIFT, COAST, STOP, LAUNCH = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class Powertrain:
    """What the simulator needs beyond the config's vehicle (engine and tyre characteristics)."""

    kind: str  #: "gears" | "cvt" | "motor"
    ratios: tuple[float, ...]  #: total ratios gear × final drive ("gears"), or (i,) ("motor")
    inertia_kgm2: tuple[float, ...]  #: J_red per gear reduced to the wheels (or one value)
    inertia_open_kgm2: float  #: reduced inertia with the clutch open (wheels, output side)
    p_max_w: float = 330e3
    t_max_nm: float = 620.0
    idle_rpm: float = 750.0
    launch_rpm: float = 1300.0
    max_rpm: float = 6800.0
    engine_inertia_kgm2: float = 0.2  #: flywheel upstream of the clutch (engine torque signal)
    drag_nm: tuple[float, float] = (18.0, 0.005)  #: engine drag torque −(c0 + c1·rpm), N·m
    regen_max_w: float = 80e3  #: motor: regenerative power limit
    regen_decel: float = 1.5  #: motor: strongest regeneration without the friction brake, m/s²
    slip_stiffness: float = 15.0  #: longitudinal force per unit slip / axle load
    cornering_stiffness: float = 7.0  #: lateral force per rad slip angle / axle load
    drive_split: tuple[float, float] = (0.4, 0.6)  #: traction share front, rear
    brake_split: tuple[float, float] = (0.65, 0.35)

    @classmethod
    def from_config(cls, cfg: Config) -> Powertrain:
        """The powertrain the config's force model implies."""
        v = cfg.vehicle
        split = {"front": (1.0, 0.0), "rear": (0.0, 1.0), "all": (0.4, 0.6)}[v.driven_axle]
        j_default = v.rotating_inertia_kgm2
        if cfg.force_model == "motor_torque":
            i = v.final_drive_ratio * (v.gear_ratios[0] if v.gear_ratios else 1.0)
            j = v.gear_inertia_kgm2[0] if v.gear_inertia_kgm2 else j_default
            return cls(
                "motor",
                (i,),
                (j,),
                j,
                p_max_w=200e3,
                t_max_nm=400.0,
                idle_rpm=0.0,
                launch_rpm=0.0,
                max_rpm=16000.0,
                engine_inertia_kgm2=0.0,
                drive_split=split,
            )
        engine_j = 0.2 if cfg.force_model == "clutch_torque" else 0.0
        if v.gear_ratios:
            ratios = tuple(g * v.final_drive_ratio for g in v.gear_ratios)
            inertia = v.gear_inertia_kgm2 or tuple(j_default for _ in ratios)
            return cls(
                "gears",
                ratios,
                tuple(inertia),
                min(inertia),
                engine_inertia_kgm2=engine_j,
                drive_split=split,
            )
        return cls(
            "cvt",
            (),
            (j_default,),
            j_default,
            p_max_w=150e3,
            t_max_nm=250.0,
            engine_inertia_kgm2=engine_j,
            drive_split=split,
        )

    def drag_torque(self, rpm: float) -> float:
        """Engine drag torque (negative) at ``rpm``."""
        return -(self.drag_nm[0] + self.drag_nm[1] * rpm) if self.kind != "motor" else 0.0


@dataclass(frozen=True)
class DriveSpec:
    """What to simulate. ``load_changes`` are (time s, new total mass kg)."""

    mass_kg: float
    profile: DriverProfile
    duration_s: float = 600.0
    seed: int = 0
    load_changes: tuple[tuple[float, float], ...] = ()
    f_r: float | None = None  #: rolling resistance coefficient (None: drawn from 0.010–0.013)
    c_x: float | None = None  #: drag coefficient (None: drawn from 0.29–0.35)
    #: True (all), False (none) or a collection of DISTURBANCES names
    disturbances: bool | frozenset[str] | tuple[str, ...] = True
    grade_max: float = 0.06
    #: True: drivetrain losses follow the power flow (in overrun the clutch gets η of the wheel
    #: power). False: F = T·i·η/r in both directions (what a constant-η model assumes).
    efficiency_by_power_flow: bool = True


@dataclass
class Drive:
    """The true state of a simulated drive, sampled at 1 kHz (index j ↔ t = j·DT)."""

    t: np.ndarray
    v: np.ndarray  #: speed over ground, m/s
    a: np.ndarray  #: dv/dt, m/s²
    s: np.ndarray  #: distance, m
    grade: np.ndarray  #: α, rad
    a_y: np.ndarray  #: lateral acceleration v²κ, m/s²
    yaw: np.ndarray  #: yaw rate v·κ, rad/s
    wind: np.ndarray  #: head wind along the road, m/s
    mass: np.ndarray  #: true total mass, kg
    m_rot: np.ndarray  #: J_red/r² of the engaged state, kg
    f_drive: np.ndarray  #: force the drivetrain delivers at the wheels, N
    f_road: np.ndarray  #: of it reaching the road (less during wheel spin), N
    f_brake: np.ndarray  #: friction brake force, N (>= 0 while moving)
    f_corner: np.ndarray  #: cornering resistance, N
    f_aero: np.ndarray  #: true aerodynamic drag with wind, N
    state: np.ndarray  #: DRIVE/SHIFT/COAST/STOP/LAUNCH per sample
    gear: np.ndarray  #: gear signal (0 = neutral / clutch open)
    brake: np.ndarray  #: brake pedal (0/1)
    clutch_torque: np.ndarray  #: N·m
    engine_torque: np.ndarray  #: N·m
    engine_speed: np.ndarray  #: rad/s
    motor_torque: np.ndarray  #: N·m
    wheel: dict[str, np.ndarray]  #: wheel_speed_fl… m/s
    temperature_k: np.ndarray
    pressure_pa: np.ndarray
    rho: np.ndarray
    f_r: float
    c_x: float
    accel_bias: float
    yaw_bias: float  #: residual offset of the (ESC-compensated) yaw-rate sensor, rad/s
    wind_steady_mps: float
    road: Road = field(repr=False)
    info: dict = field(default_factory=dict)
    #: body pitch per longitudinal acceleration, deg per g (the vehicle's; see ``a_can``)
    pitch_gradient_deg_per_g: float = 0.0

    @property
    def yaw_rate(self) -> np.ndarray:
        """What the yaw-rate sensor reads (before noise): v·κ plus its residual offset."""
        return self.yaw + self.yaw_bias

    @property
    def a_can(self) -> np.ndarray:
        """What an ideal accelerometer reads: a + g sin α (eq. 14), plus its mounting bias; on a
        body that pitches (``pitch_gradient_deg_per_g``, quasi-static) a + g sin(α + θ)."""
        theta = math.radians(self.pitch_gradient_deg_per_g) * self.a / G
        return accelerometer(self.a, self.grade + theta, self.accel_bias)

    def model_residual(self, cfg: Config) -> np.ndarray:
        """F_road − F_brake − eq. 11 with the true parameters and still air, without cornering.

        With ``disturbances=False`` this is zero to rounding; otherwise it equals the
        disturbances (wind, cornering) the estimator's model does not contain.
        """
        area = cfg.vehicle.frontal_area_m2
        return (self.f_road - self.f_brake) - driving_resistance(
            self.mass, self.grade, self.f_r, self.m_rot, self.a, self.c_x, self.rho, area, self.v
        )


#: The disturbances the estimator's model lacks, each switchable for diagnosis.
DISTURBANCES = ("wind", "gusts", "bends", "cornering", "spin", "bias")


def disturbance_set(spec: bool | frozenset[str] | tuple[str, ...] | list[str]) -> frozenset[str]:
    """True → all of DISTURBANCES, False → none, else the named ones (``ValueError`` if unknown).

    ``bends`` is the road geometry (lateral acceleration, wheel speed difference, slower driving),
    ``cornering`` the resistance force it causes (only with bends).
    """
    if spec is True:
        return frozenset(DISTURBANCES)
    if spec is False:
        return frozenset()
    names = frozenset(spec)
    unknown = names - set(DISTURBANCES)
    if unknown:
        raise ValueError(f"unknown disturbances {sorted(unknown)}; known: {DISTURBANCES}")
    return names if "bends" in names else names - {"cornering"}


def driving_resistance(
    mass: np.ndarray | float,
    grade: np.ndarray | float,
    f_r: float,
    m_rot: np.ndarray | float,
    a_x: np.ndarray | float,
    c_x: float,
    rho: np.ndarray | float,
    area: float,
    v: np.ndarray | float,
) -> np.ndarray | float:
    """Eq. (11): m g f_r cos α + m g sin α + (m + m_rot) a_x + c_x ρ/2 A v² (still air)."""
    return (
        mass * G * (f_r * np.cos(grade) + np.sin(grade))
        + (mass + m_rot) * a_x
        + c_x * rho / 2.0 * area * v * v
    )


def rotating_mass(inertia_kgm2: np.ndarray | float, radius: float) -> np.ndarray | float:
    """Eq. (12): m_rot = J_red,i / r_dyn²."""
    return inertia_kgm2 / (radius * radius)


def accelerometer(a_x: np.ndarray, grade: np.ndarray, bias: float = 0.0) -> np.ndarray:
    """Eq. (14) read backwards: the sensor feels a_x + g sin α (plus its mounting bias)."""
    return a_x + G * np.sin(grade) + bias


def air_density(pressure_pa: np.ndarray | float, temperature_k: float) -> np.ndarray | float:
    """Eq. (15): ρ = p / (R_s,dry T)."""
    return pressure_pa / (R_DRY_AIR * temperature_k)


def _choose_gear(pt: Powertrain, v: float, r: float, target_rpm: float) -> int:
    """The gear (1-based) whose engine speed at ``v`` is closest below ``target_rpm``."""
    best = 1
    for g, i in enumerate(pt.ratios, start=1):
        rpm = v / r * i / RPM
        if rpm <= target_rpm:
            return g
        best = g
    return best


def simulate_drive(cfg: Config, spec: DriveSpec) -> Drive:
    """Integrate one drive; deterministic for a given config and spec."""
    # independent streams, so a shorter drive is the beginning of a longer one (same seed)
    rng_par = np.random.default_rng([spec.seed, 1])
    rng_road = np.random.default_rng([spec.seed, 2])
    rng_wind = np.random.default_rng([spec.seed, 3])
    rng = np.random.default_rng([spec.seed, 4])  # the driver
    prof = spec.profile
    veh = cfg.vehicle
    pt = Powertrain.from_config(cfg)
    r = veh.wheel_radius_m
    eta = veh.drivetrain_efficiency
    area = veh.frontal_area_m2
    on = disturbance_set(spec.disturbances)
    spin_on = "spin" in on

    f_r = float(rng_par.uniform(0.010, 0.013))
    c_x = float(rng_par.uniform(0.29, 0.35))
    f_r = spec.f_r if spec.f_r is not None else f_r
    c_x = spec.c_x if spec.c_x is not None else c_x
    accel_bias = float(rng_par.normal(0.0, 0.02))
    accel_bias = accel_bias if "bias" in on else 0.0
    # an ESC's yaw rate is offset-compensated; what remains (≤ 0.1 °/s) is drawn from its own
    # stream so that the other parameters of a seed's drive stay as they were
    yaw_bias = float(np.random.default_rng([spec.seed, 7]).uniform(-1.0, 1.0)) * YAW_BIAS_MAX
    yaw_bias = yaw_bias if "bias" in on else 0.0
    temp_k = float(rng_par.uniform(275.0, 305.0))
    p0 = float(rng_par.uniform(95_000.0, 102_500.0))

    n_steps = round(spec.duration_s / (DT * SUB))
    n = n_steps * SUB
    horizon = max(spec.duration_s, HORIZON_S)
    length = prof.v_range_kmh[1] / 3.6 * 1.15 * horizon + 3000.0
    road = make_road(
        rng_road,
        length,
        grade_max=spec.grade_max,
        r_min_m=prof.r_bend_m[0],
        r_max_m=prof.r_bend_m[1],
    )
    # the driver looks ahead far enough to slow down at his usual deceleration
    lookahead = (prof.v_range_kmh[1] / 3.6) ** 2 / (2 * min(1.0, -prof.a_min)) + 50
    k_ahead = curvature_ahead(road, lookahead_m=min(lookahead, 600.0))
    gust, w_steady, w_dir = make_wind(rng_wind, max(n, round(horizon / DT)) + 1, DT)
    if "gusts" not in on:
        gust[:] = 0.0
    ambient = cfg.has("ambient_temperature") or cfg.has("ambient_pressure")
    if ambient:
        pressure_s = p0 * np.exp(-road.elevation_m / 8434.0)
    else:
        temp_k = cfg.environment.air_temperature_k
        pressure_s = np.full_like(road.elevation_m, cfg.environment.air_pressure_pa)
    rho_s = air_density(pressure_s, temp_k)
    kaero_s = c_x * rho_s / 2.0 * area
    sin_s = np.sin(road.grade)
    cos_s = np.cos(road.grade)
    kappa_s = road.curvature if "bends" in on else np.zeros_like(road.curvature)
    heading = np.cumsum(kappa_s) * DS_M  # a straight road without bends
    w_road = w_steady * np.cos(heading - w_dir) if "wind" in on else np.zeros_like(heading)
    if "bends" not in on:
        k_ahead = np.zeros_like(k_ahead)
    c_corner = 1.0 / (pt.cornering_stiffness * G) if "cornering" in on else 0.0

    # python lists for the hot loop (numpy scalar indexing is slow)
    sin_l, cos_l, kap_l = sin_s.tolist(), cos_s.tolist(), kappa_s.tolist()
    kaero_l, wroad_l, gust_l = kaero_s.tolist(), w_road.tolist(), gust.tolist()
    kahead_l = k_ahead.tolist()

    changes = sorted(spec.load_changes)
    m = spec.mass_kg

    # driver state
    v_lo, v_hi = (x / 3.6 for x in prof.v_range_kmh)
    if prof.start_rolling:
        v = float(rng.uniform(v_lo, 0.5 * (v_lo + v_hi)))
        v_tgt = v
    else:
        v = 0.0
        v_tgt = float(rng.uniform(v_lo, v_hi))
    s = 0.0
    seg_timer = float(rng.uniform(*prof.segment_s)) * (0.5 if prof.start_rolling else 1.0)
    wob_amp, wob_period = prof.wobble, float(rng.uniform(*prof.wobble_period_s))
    wob_target, wob_timer = float(rng.uniform(-1, 1)), float(rng.uniform(*prof.wobble_period_s))
    wob = 0.0
    next_stop = float(rng.uniform(*prof.stop_every_s)) if prof.stop_every_s else math.inf
    stopping = v == 0.0
    dwell_until = float(rng.uniform(*prof.stop_dwell_s)) * 0.3 if v == 0.0 else 0.0
    a_cmd = 0.0
    lift_decided = False

    # powertrain state
    n_gears = len(pt.ratios) if pt.kind == "gears" else 1
    up_mid = 0.5 * (prof.up_rpm[0] + prof.down_rpm[0])
    gear = _choose_gear(pt, max(v, 0.1), r, up_mid) if pt.kind == "gears" else 1
    state = DRIVE if v > 0 else STOP
    shift_t, shift_from, shift_to, shift_f0 = 0.0, gear, gear, 0.0
    t1 = 0.3 * prof.shift_s  # torque ramp down
    t2 = 0.4 * prof.shift_s  # clutch open
    t3 = 0.3 * prof.shift_s  # torque ramp up
    coast_t = 0.0
    brake_on = v == 0.0
    spin_until, spin_slip, spin_armed = -1.0, 0.0, True
    f_prev = 0.0

    # per decision records
    rec_fd = [0.0] * n_steps
    rec_loss = [0.0] * n_steps
    rec_fb = [0.0] * n_steps
    rec_gear = [0] * n_steps
    rec_from = [1] * n_steps
    rec_to = [1] * n_steps
    rec_blend = [0.0] * n_steps
    rec_state = [0] * n_steps
    rec_brake = [0] * n_steps
    rec_spin = [0.0] * n_steps
    rec_mass = [0.0] * n_steps
    rec_jrot = [0.0] * n_steps
    # per integration step records
    out_v = [0.0] * n
    out_a = [0.0] * n
    out_s = [0.0] * n

    j_rot = pt.inertia_kgm2[gear - 1] if pt.kind == "gears" else pt.inertia_kgm2[0]
    dtc = DT * SUB
    i_max_idx = len(sin_l) - 2
    for k in range(n_steps):
        t = k * dtc
        # ---- load changes (applied at their time; the driver plans a stop around them)
        while changes and t >= changes[0][0]:
            m = changes.pop(0)[1]
        if changes and not stopping:
            lead = v / prof.stop_decel * 1.6 + 6.0
            if t >= changes[0][0] - lead:
                stopping = True
                dwell_until = changes[0][0] + float(rng.uniform(4.0, 8.0))
        # ---- driver
        idx = min(int(s), i_max_idx)
        if not stopping and t >= next_stop:
            stopping = True
            dwell_until = math.inf  # set when standing still
            next_stop = (
                t + float(rng.uniform(*prof.stop_every_s)) if prof.stop_every_s else math.inf
            )
        if stopping:
            if v <= 0.0 and dwell_until == math.inf:
                dwell_until = t + float(rng.uniform(*prof.stop_dwell_s))
            if v <= 0.0 and t >= dwell_until:
                stopping = False
                v_tgt = float(rng.uniform(v_lo, v_hi))
                seg_timer = float(rng.uniform(*prof.segment_s))
        seg_timer -= dtc
        if seg_timer <= 0.0:
            v_tgt = float(rng.uniform(v_lo, v_hi))
            seg_timer = float(rng.uniform(*prof.segment_s))
        wob_timer -= dtc
        if wob_timer <= 0.0:
            wob_target = float(rng.uniform(-1.0, 1.0))
            wob_period = float(rng.uniform(*prof.wobble_period_s))
            wob_timer = wob_period
        # wobble: smooth random walk towards a new target every period (lead-car behaviour)
        wob += (wob_target * wob_amp - wob) * dtc / (0.3 * wob_period)
        v_goal = 0.0
        if stopping:
            if v > 1.0:
                a_des = -min(prof.stop_decel, max(0.4, 0.25 * v))
            else:
                a_des = -0.8 * prof.stop_decel if v > 0 else 0.0
        else:
            k_a = kahead_l[idx]
            v_cap = math.sqrt(prof.ay_max / k_a) if k_a > 1e-6 else 1e9
            v_goal = min(v_tgt, v_cap)
            a_des = prof.kp * (v_goal - v) + wob
            a_des = min(prof.a_max, max(prof.a_min, a_des))
        step = prof.jerk * dtc
        a_cmd += min(step, max(-step, a_des - a_cmd))

        # ---- powertrain
        ca, sa, kap = cos_l[idx], sin_l[idx], kap_l[idx]
        vw = v + wroad_l[idx] + gust_l[k * SUB]
        ay = v * v * kap
        res = m * G * (f_r * ca + sa) + kaero_l[idx] * vw * abs(vw) + m * c_corner * ay * ay
        if pt.kind == "gears":
            i_tot = pt.ratios[gear - 1]
            rpm = v / r * i_tot / RPM
            w_e = max(rpm, pt.idle_rpm) * RPM
            f_max = min(pt.t_max_nm, pt.p_max_w / w_e) * i_tot * eta / r
            f_drag = pt.drag_torque(max(rpm, pt.idle_rpm)) * i_tot / (eta * r)
        elif pt.kind == "motor":
            i_tot = pt.ratios[0]
            f_max = min(pt.t_max_nm * i_tot * eta / r, pt.p_max_w * eta / max(v, 1.0))
            f_drag = -min(pt.regen_decel * m, pt.regen_max_w / max(v, 0.5))
            rpm = v / r * i_tot / RPM
        else:
            i_tot = 1.0
            f_max = min(pt.t_max_nm * 12.0 * eta / r, pt.p_max_w * eta / max(v, 1.0))
            rpm0 = 900.0 + 15.0 * v * 3.6
            f_drag = max(-0.1 * m * G, pt.drag_torque(rpm0) * rpm0 * RPM / (eta * max(v, 1.0)))
            rpm = rpm0
        j_closed = pt.inertia_kgm2[gear - 1] if pt.kind == "gears" else pt.inertia_kgm2[0]
        f_need = res + (m + j_closed / (r * r)) * a_cmd

        blend = 0.0
        g_from = g_to = gear
        g_sig = gear
        fb = 0.0
        if state == SHIFT:
            shift_t += dtc
            j_rot = pt.inertia_kgm2[shift_from - 1]
            if shift_t < t1:
                fd = shift_f0 * (1.0 - shift_t / t1)
                g_sig, g_from, g_to = shift_from, shift_from, shift_from
            elif shift_t < t1 + t2:
                fd = 0.0
                g_sig, g_from, g_to = 0, shift_from, shift_to
                blend = (shift_t - t1) / t2
                j_rot = pt.inertia_open_kgm2
            else:
                gear = shift_to
                g_sig = g_from = g_to = gear
                j_rot = pt.inertia_kgm2[gear - 1]
                f_need = res + (m + j_rot / (r * r)) * a_cmd
                target = min(max(f_need, f_drag), f_max)
                fd = target * min(1.0, (shift_t - t1 - t2) / t3)
                if shift_t >= t1 + t2 + t3:
                    state = DRIVE
            if brake_on and f_need < fd:
                fb = fd - f_need
            elif brake_on:
                brake_on = False
        elif state == STOP:
            fd = 0.0
            g_sig = 0
            j_rot = pt.inertia_open_kgm2
            brake_on = True
            fb = 0.0  # holding: the loop keeps v = 0
            if not stopping and a_cmd > 0.0:
                state = LAUNCH if pt.kind != "motor" else DRIVE
                gear = 1
                brake_on = False
        elif state == COAST:
            coast_t += dtc
            fd = 0.0
            g_sig = 0
            j_rot = pt.inertia_open_kgm2
            brake_on = False
            if a_des > 0.1 or a_des < -0.6 or v < 6.0 or coast_t > 25.0 or stopping:
                # re-engage in the gear that fits the speed: a shift whose open phase is over
                state = SHIFT
                shift_from = gear
                shift_to = (
                    _choose_gear(pt, v, r, 0.5 * (prof.up_rpm[0] + prof.down_rpm[1]))
                    if pt.kind == "gears"
                    else 1
                )
                gear = shift_to
                shift_from = shift_to
                shift_t = t1 + t2
                shift_f0 = 0.0
        else:  # DRIVE or LAUNCH
            j_rot = j_closed
            if state == LAUNCH and (pt.kind != "gears" or rpm > pt.launch_rpm):
                state = DRIVE
            # lift-off: perhaps coast with the clutch open
            if a_cmd < 0.0 and f_prev >= 0.0 and not lift_decided:
                lift_decided = True
                if (
                    rng.random() < prof.coast_prob
                    and v > 9.0
                    and not stopping
                    and pt.kind != "motor"
                ):
                    state = COAST
                    coast_t = 0.0
            if a_cmd > 0.05:
                lift_decided = False
            if state == COAST:
                fd = 0.0
                g_sig = 0
                j_rot = pt.inertia_open_kgm2
            else:
                # the driver brakes when engine drag is not enough and he is too fast (or wants
                # a firm deceleration); otherwise he lets the car run on the engine drag
                wants_brake = stopping or a_des < -0.5 or v > v_goal + prof.overspeed_mps
                if f_need >= f_drag:
                    if brake_on and f_need < f_drag + 0.02 * m:
                        fd, fb = f_drag, max(0.0, f_drag - f_need)
                    else:
                        brake_on = False
                        fd = min(f_need, f_max)
                else:
                    fd = f_drag
                    if (brake_on and a_des < 0.0) or (wants_brake and f_need < f_drag - 0.03 * m):
                        brake_on = True
                        fb = f_drag - f_need
                    else:
                        brake_on = False
                # below idle in first gear while braking to a stop: open the clutch
                if pt.kind == "gears" and gear == 1 and rpm < pt.idle_rpm * 1.2 and a_cmd < 0:
                    fd = 0.0
                    g_sig = 0
                    j_rot = pt.inertia_open_kgm2
                    fb = max(0.0, -f_need)  # the brake takes over from the engine drag
                    brake_on = fb > 0.0
                if stopping and v <= 0.0:
                    state = STOP
                # gear changes
                if pt.kind == "gears" and state == DRIVE and g_sig != 0 and v > 2.0:
                    demand = min(1.0, max(0.0, a_cmd / prof.a_max))
                    up = prof.up_rpm[0] + (prof.up_rpm[1] - prof.up_rpm[0]) * demand
                    down = prof.down_rpm[0] + (prof.down_rpm[1] - prof.down_rpm[0]) * demand
                    new = gear
                    if gear < n_gears and rpm > up:
                        new = gear + 1
                    elif gear > 1 and rpm < down:
                        new = gear - 1
                    elif gear > 1 and f_need > 0.97 * f_max and a_cmd > 0.2:
                        rpm_lower = v / r * pt.ratios[gear - 2] / RPM
                        if rpm_lower < min(prof.up_rpm[1], pt.max_rpm - 300):
                            new = gear - 1
                    if new != gear:
                        state = SHIFT
                        shift_t, shift_from, shift_to, shift_f0 = 0.0, gear, new, fd
                # wheel spin on a hard launch / kick-down
                if (
                    spin_on
                    and spin_armed
                    and fd > 0.32 * m * G
                    and prof.spin_prob > 0
                    and spin_until < t
                ):
                    spin_armed = False
                    if rng.random() < prof.spin_prob * 5:
                        spin_until = t + float(rng.uniform(0.4, 1.2))
                        spin_slip = float(rng.uniform(0.06, 0.15))
                if fd < 0.2 * m * G:
                    spin_armed = True
        if state != SHIFT and state != COAST and g_sig != 0:
            g_from = g_to = gear
        loss = 0.12 if (t < spin_until and fd > 0) else 0.0
        f_prev = fd if state not in (COAST, SHIFT) else f_prev

        rec_fd[k] = fd
        rec_loss[k] = loss
        rec_fb[k] = fb
        rec_gear[k] = g_sig if pt.kind == "gears" else (1 if v > 0 or fd > 0 else 0)
        rec_from[k] = g_from
        rec_to[k] = g_to
        rec_blend[k] = blend
        rec_state[k] = state
        rec_brake[k] = 1 if brake_on else 0
        rec_spin[k] = spin_slip if loss > 0 else 0.0
        rec_mass[k] = m
        rec_jrot[k] = j_rot

        # ---- integrate the force balance at 1 kHz
        f_road = fd * (1.0 - loss)
        m_eff = m + j_rot / (r * r)
        inv_m = 1.0 / m_eff
        mc = m * c_corner
        mg = m * G
        j0 = k * SUB
        for j in range(j0, j0 + SUB):
            idx = min(int(s), i_max_idx)
            vw = v + wroad_l[idx] + gust_l[j]
            kap = kap_l[idx]
            ay = v * v * kap
            res = mg * (f_r * cos_l[idx] + sin_l[idx]) + kaero_l[idx] * vw * abs(vw)
            res += mc * ay * ay
            if v <= 0.0:
                # standing: brakes hold unless the drive overcomes gravity and rolling
                a = (f_road - mg * (f_r * cos_l[idx] + sin_l[idx])) * inv_m
                if a <= 0.0 or brake_on:
                    a = 0.0
            else:
                a = (f_road - fb - res) * inv_m
                if v + a * DT < 0.0:
                    a = -v / DT
            out_v[j] = v
            out_a[j] = a
            out_s[j] = s
            s += v * DT + 0.5 * a * DT * DT
            v += a * DT
            if v < 1e-9:
                v = 0.0

    # ---------------- vectorised post-processing at 1 kHz
    rep = np.repeat
    v_a = np.asarray(out_v)
    a_a = np.asarray(out_a)
    s_a = np.asarray(out_s)
    t_a = np.arange(n) * DT
    idx_a = np.minimum(s_a.astype(np.int64), i_max_idx)
    grade = road.grade[idx_a]
    kap_a = kappa_s[idx_a]
    wind = w_road[idx_a] + gust[:n]
    mass = rep(np.asarray(rec_mass), SUB)
    j_rot_a = rep(np.asarray(rec_jrot), SUB)
    m_rot = rotating_mass(j_rot_a, r)
    fd_a = rep(np.asarray(rec_fd), SUB)
    loss_a = rep(np.asarray(rec_loss), SUB)
    f_road_a = fd_a * (1.0 - loss_a)
    fb_a = rep(np.asarray(rec_fb), SUB)
    state_a = rep(np.asarray(rec_state, dtype=np.int8), SUB)
    gear_a = rep(np.asarray(rec_gear, dtype=np.int16), SUB)
    brake_a = rep(np.asarray(rec_brake, dtype=np.int8), SUB)
    rho_a = rho_s[idx_a]
    vw = v_a + wind
    f_aero = kaero_s[idx_a] * vw * np.abs(vw)
    a_y = v_a**2 * kap_a
    f_corner = mass * c_corner * a_y**2
    # standing still, or the last step into a stop: the brake holds / stops the car with the
    # force the balance needs (at a standstill it may point either way)
    balance = (
        f_road_a
        - mass * G * (f_r * np.cos(grade) + np.sin(grade))
        - f_aero
        - f_corner
        - (mass + m_rot) * a_a
    )
    v_next = np.append(v_a[1:], v_a[-1] + a_a[-1] * DT)
    held = (v_a <= 0.0) | (v_next <= 0.0)
    fb_a = np.where(held, balance, fb_a)

    # wheel speeds: yaw in bends, longitudinal slip on the driven / braked axles
    fz_axle = mass * G / 2.0
    fx_front = pt.drive_split[0] * f_road_a - pt.brake_split[0] * fb_a
    fx_rear = pt.drive_split[1] * f_road_a - pt.brake_split[1] * fb_a
    spin = rep(np.asarray(rec_spin), SUB)
    slip_f = fx_front / (pt.slip_stiffness * fz_axle) + spin * (pt.drive_split[0] > 0)
    slip_r = fx_rear / (pt.slip_stiffness * fz_axle) + spin * (pt.drive_split[1] > 0)
    half = v_a * kap_a * veh.track_width_m / 2.0
    wheel = {
        "wheel_speed_fl": (v_a - half) * (1 + slip_f),
        "wheel_speed_fr": (v_a + half) * (1 + slip_f),
        "wheel_speed_rl": (v_a - half) * (1 + slip_r),
        "wheel_speed_rr": (v_a + half) * (1 + slip_r),
    }
    for w in wheel.values():
        np.maximum(w, 0.0, out=w)
    f0, fr_ = pt.drive_split
    v_driven = ((wheel["wheel_speed_fl"] + wheel["wheel_speed_fr"]) * f0 / 2) + (
        (wheel["wheel_speed_rl"] + wheel["wheel_speed_rr"]) * fr_ / 2
    )
    v_driven = v_driven / max(f0 + fr_, 1e-9)

    # torques: efficiency in the direction of the power flow
    eta_back = eta if spec.efficiency_by_power_flow else 1.0 / eta
    clutch = np.zeros(n)
    motor = np.zeros(n)
    engine_speed = np.zeros(n)
    if pt.kind == "gears":
        ratios = np.asarray((1.0, *pt.ratios))  # index by gear number; 0 → 1 (unused)
        g_sig = gear_a.astype(np.int64)
        i_sig = ratios[g_sig]
        closed = g_sig > 0
        tq = np.where(fd_a >= 0, fd_a * r / (i_sig * eta), fd_a * r * eta_back / i_sig)
        clutch = np.where(closed, tq, 0.0)
        i_from = ratios[rep(np.asarray(rec_from), SUB)]
        i_to = ratios[rep(np.asarray(rec_to), SUB)]
        b = rep(np.asarray(rec_blend), SUB)
        w_sync = v_driven / r * ((1 - b) * i_from + b * i_to)
        idle = pt.idle_rpm * RPM
        engine_speed = np.maximum(w_sync, idle)
        launch = state_a == LAUNCH
        engine_speed = np.where(launch, np.maximum(w_sync, pt.launch_rpm * RPM), engine_speed)
        engine_speed = np.where(
            (state_a == COAST) | (state_a == STOP) | ((~closed) & (state_a != SHIFT)),
            idle,
            engine_speed,
        )
    elif pt.kind == "motor":
        i = pt.ratios[0]
        motor = np.where(fd_a >= 0, fd_a * r / (i * eta), fd_a * r * eta_back / i)
        engine_speed = v_driven / r * i
    else:  # cvt: engine speed from a map of speed and power
        p_w = fd_a * v_a
        rpm = np.clip(900.0 + 15.0 * v_a * 3.6 + 25.0 * np.maximum(p_w, 0) / 1e3, 750.0, 5500.0)
        from scipy.signal import lfilter

        alpha = DT / 0.4
        rpm = lfilter([alpha], [1.0, alpha - 1.0], rpm, zi=[rpm[0] * (1 - alpha)])[0]
        engine_speed = rpm * RPM
        clutch = np.where(
            fd_a >= 0, fd_a * v_a / (eta * engine_speed), fd_a * v_a * eta_back / engine_speed
        )
    engine_torque = clutch + pt.engine_inertia_kgm2 * np.gradient(engine_speed, DT)
    if pt.kind == "gears":
        # open clutch: the engine idles; its torque only changes its own speed
        open_ = gear_a == 0
        engine_torque = np.where(
            open_, pt.engine_inertia_kgm2 * np.gradient(engine_speed, DT), engine_torque
        )

    info = {
        "distance_m": float(s_a[-1]) if n else 0.0,
        "v_max_kmh": float(v_a.max() * 3.6) if n else 0.0,
        "v_mean_kmh": float(v_a.mean() * 3.6) if n else 0.0,
        "grade_min": float(np.tan(grade).min()) if n else 0.0,
        "grade_max": float(np.tan(grade).max()) if n else 0.0,
        "shifts": int(np.sum(np.diff((np.asarray(rec_state) == SHIFT).astype(np.int8)) == 1)),
        "share_brake": float(brake_a.mean()) if n else 0.0,
        "share_coast": float(np.mean(state_a == COAST)) if n else 0.0,
        "share_stop": float(np.mean(state_a == STOP)) if n else 0.0,
        "share_shift": float(np.mean(state_a == SHIFT)) if n else 0.0,
        "a_abs_p95": float(np.percentile(np.abs(a_a), 95)) if n else 0.0,
        "a_y_abs_max": float(np.abs(a_y).max()) if n else 0.0,
        "temperature_k": temp_k,
    }
    return Drive(
        t=t_a,
        v=v_a,
        a=a_a,
        s=s_a,
        grade=grade,
        a_y=a_y,
        yaw=v_a * kap_a,
        wind=wind,
        mass=mass,
        m_rot=m_rot,
        f_drive=fd_a,
        f_road=f_road_a,
        f_brake=fb_a,
        f_corner=f_corner,
        f_aero=f_aero,
        state=state_a,
        gear=gear_a,
        brake=brake_a,
        clutch_torque=clutch,
        engine_torque=engine_torque,
        engine_speed=engine_speed,
        motor_torque=motor,
        wheel=wheel,
        temperature_k=np.full(n, temp_k),
        pressure_pa=pressure_s[idx_a],
        rho=rho_a,
        f_r=f_r,
        c_x=c_x,
        accel_bias=accel_bias,
        yaw_bias=yaw_bias,
        wind_steady_mps=w_steady if "wind" in on else 0.0,
        road=road,
        info=info,
        pitch_gradient_deg_per_g=veh.pitch_gradient_deg_per_g,
    )
