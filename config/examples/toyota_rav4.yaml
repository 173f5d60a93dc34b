# Toyota RAV4 2017-18, gasoline (XA40, 2.5 L 2AR-FE, 6-speed automatic), powertrain bus,
# on opendbc's toyota_new_mc_pt_generated.dbc (MIT, copied to dbc/ with its licence).
# Checked against one real minute: tests/data/real/rav4_seg40_bus0.candump.log (comma2k19, MIT).
#
# What this car offers and lacks:
# - no clutch torque, no engaged-gear signal (GEAR_PACKET.GEAR is the P/R/N/D/S lever), so the
#   force comes from engine power: F = eta * T_eng * omega_eng / v  (force model engine_power);
# - no ambient temperature/pressure on this bus: the environment below is used (eq. 15);
# - KINEMATICS.ACCEL_X reads positive when decelerating, hence scale -1; it includes gravity
#   (it is an accelerometer), which is what the mass column needs (eq. 14);
# - rates differ: KINEMATICS and WHEEL_SPEEDS 83 Hz, SPEED 41.5 Hz, ENGINE_RPM 42.5 Hz,
#   GAS_PEDAL and PCM_CRUISE 31.5 Hz, GEAR_PACKET 1 Hz (its timeout below is 2.5 s).
name: Toyota RAV4 2018 (gasoline)
dbc: ../../dbc/toyota_new_mc_pt_generated.dbc

vehicle:
  name: Toyota RAV4 2018 gasoline
  # Toyota's 2018 RAV4 specifications: overall width 72.6 in (1.845 m), height 65.4 in (1.660 m,
  # without roof rails). Frontal area ~0.84 * width * height, the usual passenger-car
  # approximation: an estimate, not a published figure (it only scales the c_x estimate).
  frontal_area_m2: 2.57
  # Tyre 225/65R17 (2018 RAV4 LE/XLE): unloaded radius 17*25.4/2 + 0.65*225 = 362 mm; the
  # dynamic rolling radius of a radial tyre is ~3 % smaller -> 0.351 m. The engine-power model
  # needs it only for the rotating mass m_rot = J / r^2 (eq. 12).
  wheel_radius_m: 0.351
  # 6-speed planetary automatic transaxle incl. final drive, converter locked: 0.85-0.90 is the
  # range commonly quoted for stepped automatics (e.g. Kluger & Long, SAE 1999-01-1259); 0.87 is
  # its middle, not fitted to this car. It also absorbs accessory loads (alternator, A/C), which
  # ETQREAL (the ECU's actual engine torque) does not subtract.
  drivetrain_efficiency: 0.87
  # Rotating parts reduced to the wheels (eq. 12, no engaged gear known): four 17" alloy wheels
  # with 225/65R17 tyres ~1.0 kg m^2 each (approximate) = 4.0, plus the engine side (crank
  # train, flexplate, converter pump; ~0.2 kg m^2 for a 2.5 L four, an estimate) times the
  # squared overall ratio omega_eng/omega_wheel, median 4.15 in the real minute (3rd/4th gear at
  # 29-73 km/h): 0.2 * 4.15^2 = 3.4. ETQREAL is the engine's torque before it accelerates its
  # own inertia, so that inertia belongs here.
  rotating_inertia_kgm2: 7.4
  driven_axle: front             # FWD, and the AWD version drives the front axle when cruising
  track_width_m: 1.57            # front tread ~61.8 in (approximate)
  # opendbc's TOYOTA_RAV4 mass 3650 lb = 1656 kg curb; GVWR ~2130 kg; wide bounds on purpose.
  mass_min_kg: 1300
  mass_max_kg: 2600

force:
  model: engine_power

environment:                     # comma2k19 drive: I-280, California, August, 08:34 local
  air_temperature_k: 291.15
  air_pressure_pa: 101000

signals:
  # Nm, the ECU's actual engine torque. It leads the accelerometer (the driveline's lag behind
  # the engine, or the accelerometer's filter): over the real minute canmass check finds the
  # force T*omega/v 57 ms ahead (peak correlation 0.86; halves -47 / -81 ms, a log too short
  # for the halves to agree, so no warning), and the replay's std is smallest at 100-120 ms
  # (55 kg). Declared conservatively as 60 ms: std 130 -> 88 kg, mass 1805 -> 1815 kg.
  engine_torque: {message: GAS_PEDAL, signal: ETQREAL, delay_s: -0.06}
  engine_speed: {message: ENGINE_RPM, signal: RPM}              # rpm
  vehicle_speed: {message: SPEED, signal: SPEED}                # km/h
  acceleration: {message: KINEMATICS, signal: ACCEL_X, scale: -1}  # m/s^2, + = braking there
  wheel_speed_fl: {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_FL}  # km/h
  wheel_speed_fr: {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_FR}
  wheel_speed_rl: {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_RL}
  wheel_speed_rr: {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_RR}
  # The lever GEAR_PACKET.GEAR is D=0, S=1, N=8, R=16, P=32: read as a gear it would make "D"
  # look like neutral (0). Its sibling DRIVE_ENGAGED is 1 in drive and 0 otherwise, so it is
  # used as the gear role: "not in drive" reads as gear 0 (neutral) and is excluded by the gate.
  # No engaged gear exists on this bus; the engine-power model does not need one.
  gear: {message: GEAR_PACKET, signal: DRIVE_ENGAGED}
  # No yaw_rate (so no wind model): KINEMATICS.YAW_RATE (0.244 deg/s steps) turns with the wheel
  # speeds but reads 0.27 deg/s below them over the real minute (canmass check with a yaw_rate
  # line added): a gyro without the ESC's offset compensation, which would turn the heading.
  brake:
    - {message: BRAKE_MODULE, signal: BRAKE_PRESSED}    # the driver's pedal switch
    - {message: PCM_CRUISE, signal: ACC_BRAKING}        # the adaptive cruise brakes without it

timeouts_s:
  default: 0.5
  gear: 2.5                      # GEAR_PACKET is sent at 1 Hz

noise_std:                       # raw 1-sigma, SI units
  engine_torque: 5.0             # N m (ETQREAL resolution 0.03 N m; the noise is the estimate's)
  engine_speed: 1.0              # rad/s
  vehicle_speed: 0.05            # m/s
  acceleration: 0.05             # m/s^2 (ACCEL_X resolution 0.036 m/s^2 plus body vibration)
  wheel_speed: 0.05              # m/s

gate:
  v_min_mps: 5.0                 # F = P / v: keep away from low speed
  a_min_mps2: 0.05
  slip_max: 0.05
  lat_accel_max_mps2: 0.6
  dilate_s: 2.0
  startup_s: 2.0
  shift_dilate_s: 1.0

estimator:
  method: tls
  batch_s: 5.0
  outlier_band_sigma: 2.5
  outlier_passes: 5
  valid_rel_std: 0.01

output:                          # this car's DBC has no MassEstimate: take it from canmass.dbc
  message: MassEstimate
  dbc: canmass
