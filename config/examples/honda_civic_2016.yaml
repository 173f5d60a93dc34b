# Honda Civic 2016 Touring (1.5 L turbo, CVT), on opendbc's honda_civic_touring_2016_can_generated
# DBC. opendbc ships only its generator templates; `opendbc:NAME_generated` composes the template
# with its CM_ "IMPORT ..." includes the way opendbc's generator does. The shared Honda include
# has two CM_ SG_ lines without a signal name (_honda_common.dbc:207-208): canmass drops those
# comments with a warning naming the include's file and line.
#
# Roles: no clutch torque, and the CVT reports no engaged ratio, so the force comes from engine
# power (F = eta * T * omega / v) with GAS_PEDAL_2.ENGINE_TORQUE_ESTIMATE and ENGINE_DATA.ENGINE_RPM.
# The lever GEARBOX_CVT.GEAR_SHIFTER (P=1 R=2 N=3 D=4 L=7 S=10) is not a gear: its sibling
# NOT_FORWARD_GEAR goes into the brake list (the list of "excluded while non-zero" flags) instead.
# VEHICLE_DYNAMICS.LONG_ACCEL is, per its DBC comment, a wheel-speed derivative (blind to the
# grade): the accelerometer is KINEMATICS.LONG_ACCEL (its DBC factor -0.02 already makes it
# + forwards). No ambient signals: the environment below is used.
name: Honda Civic 2016 Touring CVT
dbc: opendbc:honda_civic_touring_2016_can_generated

vehicle:
  name: Honda Civic 2016 Touring sedan (1.5T CVT)
  # width 1.799 m x height 1.416 m (2016 Civic sedan) x 0.84 (usual passenger-car approximation)
  frontal_area_m2: 2.14
  # 235/40R18: unloaded radius 18*25.4/2 + 0.40*235 = 323 mm, dynamic ~3 % less
  wheel_radius_m: 0.313
  # CVT with locked converter, incl. final drive and oil pump: belt CVTs reach ~0.85-0.90 at part
  # load (approximate, not measured for this car)
  drivetrain_efficiency: 0.86
  # four 18" wheels ~0.9 kg m^2 each + engine side ~0.15 kg m^2 x (CVT overall ratio ~4)^2
  rotating_inertia_kgm2: 6.0
  driven_axle: front
  track_width_m: 1.55
  mass_min_kg: 1000            # curb about 1310 kg
  mass_max_kg: 1900            # GVW about 1770 kg

force:
  model: engine_power

signals:
  engine_torque: {message: GAS_PEDAL_2, signal: ENGINE_TORQUE_ESTIMATE}    # Nm
  engine_speed: {message: ENGINE_DATA, signal: ENGINE_RPM}                 # rpm
  vehicle_speed: {message: CAR_SPEED, signal: CAR_SPEED}                   # kph
  acceleration: {message: KINEMATICS, signal: LONG_ACCEL}                  # m/s2
  wheel_speed_fl: {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_FL}          # kph
  wheel_speed_fr: {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_FR}
  wheel_speed_rl: {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_RL}
  wheel_speed_rr: {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_RR}
  brake:
    - {message: POWERTRAIN_DATA, signal: BRAKE_PRESSED}        # the driver's pedal
    - {message: BRAKE_COMMAND, signal: COMPUTER_BRAKE_REQUEST}  # the adaptive cruise brakes
    - {message: GEARBOX_CVT, signal: NOT_FORWARD_GEAR}         # P, R or N on the lever

noise_std:
  engine_torque: 5.0
  engine_speed: 1.0
  vehicle_speed: 0.05
  acceleration: 0.05
  wheel_speed: 0.05

gate:
  v_min_mps: 5.0                 # F = P / v: keep away from low speed

estimator:
  method: tls

output:                          # this car's DBC has no MassEstimate: take it from canmass.dbc
  message: MassEstimate
  dbc: canmass
