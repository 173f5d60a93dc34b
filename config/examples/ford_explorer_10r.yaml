# Ford Explorer 2020 (CD6 platform), 2.3 EcoBoost with the 10-speed automatic, on opendbc's
# ford_lincoln_base_pt.dbc (MIT, from the installed opendbc package; it loads strictly).
#
# Roles: Ford reports the transmission input torque (VehicleOperatingModes.TrnAin_Tq_Actl, N m)
# and the engaged gear (PowertrainData_10.GearPos_D_Actl: 0 = neutral, 1..10, 14 = reverse), so
# the clutch_torque model applies with the input torque in place of the clutch torque. Wheel
# speeds come as wheel angular speed (rad/s): scale = dynamic radius turns them into m/s. Ambient
# temperature and pressure exist (EngineClimateData), so air density follows eq. 15 live.
name: Ford Explorer 2020 2.3 EcoBoost 10R60
dbc: opendbc:ford_lincoln_base_pt

vehicle:
  name: Ford Explorer 2020 2.3 EcoBoost (RWD)
  # width 2.004 m x height 1.778 m x 0.84 (usual approximation): 2.99 m^2.
  frontal_area_m2: 2.99
  # 255/65R18: unloaded radius 18*25.4/2 + 0.65*255 = 394 mm, dynamic ~3 % less.
  wheel_radius_m: 0.383
  # Approximate 10R60 ratios and axle ratio (replace with your car's).
  gear_ratios: [4.71, 2.99, 2.15, 1.77, 1.52, 1.28, 1.00, 0.85, 0.69, 0.64]
  final_drive_ratio: 3.58
  # four wheels 6.4 kg m^2 + input side ~0.08 kg m^2 * (i*i_f)^2
  gear_inertia_kgm2: [29.1, 15.6, 11.1, 9.6, 8.8, 8.1, 7.4, 7.1, 6.9, 6.8]
  drivetrain_efficiency: 0.90  # planetary automatic, input shaft to wheels, converter locked
  driven_axle: rear
  track_width_m: 1.70
  mass_min_kg: 1700            # curb about 1970 kg
  mass_max_kg: 3200            # GVWR about 2770 kg, plus a trailer's tongue load

force:
  model: clutch_torque

signals:
  clutch_torque: {message: VehicleOperatingModes, signal: TrnAin_Tq_Actl}      # N m
  engine_speed: {message: EngVehicleSpThrottle, signal: EngAout_N_Actl}        # rpm
  gear: {message: PowertrainData_10, signal: GearPos_D_Actl}
  vehicle_speed: {message: BrakeSysFeatures, signal: Veh_V_ActlBrk}            # kph
  # VehLongComp_A_Actl: the ABS module's compensated longitudinal accelerometer (it feels the
  # grade, eq. 14); VehLongOvrGnd_A_Est (over ground) would not.
  acceleration: {message: BrakeSnData_3, signal: VehLongComp_A_Actl}           # m/s^2
  wheel_speed_fl: {message: WheelSpeed, signal: WhlFl_W_Meas, scale: 0.383, unit: m/s}
  wheel_speed_fr: {message: WheelSpeed, signal: WhlFr_W_Meas, scale: 0.383, unit: m/s}
  wheel_speed_rl: {message: WheelSpeed, signal: WhlRl_W_Meas, scale: 0.383, unit: m/s}
  wheel_speed_rr: {message: WheelSpeed, signal: WhlRr_W_Meas, scale: 0.383, unit: m/s}
  brake:
    # 1 = Driver_Not_Braking, 2 = Driver_Braking, 0/3 not allowed: offset -1 makes only
    # "not braking" read 0 (any non-zero source excludes the row).
    - {message: EngBrakeData, signal: BpedDrvAppl_D_Actl, offset: -1}
    # total brake torque (4 N m steps), non-zero also when the adaptive cruise brakes; /4 so
    # that one step reads 1
    - {message: BrakeSnData_4, signal: BrkTot_Tq_Actl, scale: 0.25}
  ambient_temperature: {message: EngineClimateData, signal: AirAmb_Te_Actl}    # degC
  ambient_pressure: {message: EngineClimateData, signal: AirAmb_P_Actl}        # mbar

timeouts_s:
  default: 0.5
  ambient_temperature: 5.0
  ambient_pressure: 5.0

noise_std:
  clutch_torque: 5.0
  vehicle_speed: 0.05
  acceleration: 0.05
  wheel_speed: 0.05

estimator:
  method: tls

output:                          # this car's DBC has no MassEstimate: take it from canmass.dbc
  message: MassEstimate
  dbc: canmass
  frame_id: 0x690                # 0x6A0 is a PCM diagnostic response on this bus
