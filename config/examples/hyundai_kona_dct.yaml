# Hyundai Kona 1.6 T-GDI with the 7-speed dual-clutch gearbox (Hyundai/Kia), on opendbc's
# hyundai_kia_generic.dbc (MIT, from the installed opendbc package). That file has two message
# comments written "CM_ 145 ..." without BO_; canmass reads them as CM_ BO_ and warns.
#
# Roles: the DCT reports the torque its clutch transmits (TCU_DCT13.Clutch_Driving_Tq, N m) and
# the current gear (TCU12.CUR_GR: 1..7 = gear, 0 = P/N, 14 = R), so the paper's clutch_torque
# model applies. Missing: a fine vehicle speed (EMS11.VS and TCU12.VS_TCU have 1 km/h steps,
# CLU11.CF_Clu_Vanz is the cluster's 0.5 km/h "km/h or MPH") -> the non-driven rear-left wheel
# speed (0.03 km/h steps) stands in; no ambient pressure (environment below is used).
# Engine torque: EMS11.TQI_ACOR is in % of TQ_STND, not needed by this force model.
name: Hyundai Kona 1.6 T-GDI 7DCT
dbc: opendbc:hyundai_kia_generic

vehicle:
  name: Hyundai Kona 1.6 T-GDI 7DCT (FWD)
  # width 1.800 m x height 1.550 m x 0.84 (usual passenger-car approximation): 2.34 m^2.
  frontal_area_m2: 2.34
  # 235/45R18: unloaded radius 18*25.4/2 + 0.45*235 = 334 mm, dynamic ~3 % less.
  wheel_radius_m: 0.324
  # Illustrative OVERALL ratios (gear x final drive; the DCT has two final drives) of a 7-speed
  # DCT in a 1.6 T-GDI compact SUV; replace with your car's.
  gear_ratios: [15.9, 9.9, 6.4, 4.6, 3.6, 2.9, 2.4]
  final_drive_ratio: 1.0
  # four wheels 3.2 kg m^2 + clutch/input side ~0.02 kg m^2 * (overall ratio)^2
  gear_inertia_kgm2: [8.3, 5.2, 4.0, 3.6, 3.5, 3.4, 3.3]
  drivetrain_efficiency: 0.93  # dry DCT, clutch to wheels
  driven_axle: front
  track_width_m: 1.56
  mass_min_kg: 1100            # curb about 1400-1480 kg
  mass_max_kg: 2200            # GVW about 1870 kg

force:
  model: clutch_torque

signals:
  clutch_torque: {message: TCU_DCT13, signal: Clutch_Driving_Tq}               # N m
  engine_speed: {message: EMS11, signal: N}                                    # rpm
  gear: {message: TCU12, signal: CUR_GR}
  vehicle_speed: {message: WHL_SPD11, signal: WHL_SPD_RL}                      # km/h
  # ESP12.LONG_ACCEL: the ESC's longitudinal accelerometer (feels the grade, eq. 14).
  acceleration: {message: ESP12, signal: LONG_ACCEL}                           # m/s^2
  wheel_speed_fl: {message: WHL_SPD11, signal: WHL_SPD_FL}
  wheel_speed_fr: {message: WHL_SPD11, signal: WHL_SPD_FR}
  wheel_speed_rl: {message: WHL_SPD11, signal: WHL_SPD_RL}
  wheel_speed_rr: {message: WHL_SPD11, signal: WHL_SPD_RR}
  brake:
    - {message: TCS13, signal: DriverBraking}
    - {message: TCS13, signal: BrakeLight}   # lit by the ESC also when the cruise brakes
  ambient_temperature: {message: DATC11, signal: CR_Datc_OutTempC, unit: degC}  # DBC says "deg"

timeouts_s:
  default: 0.5
  ambient_temperature: 5.0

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
