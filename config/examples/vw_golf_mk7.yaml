# Volkswagen Golf VII (MQB platform), 1.4 TSI with a 6-speed manual gearbox, on opendbc's
# vw_mqb.dbc (MIT, from the installed opendbc package). The MQB DBC loads only with
# strict=False (overlapping PLA_01 signals); canmass warns and carries on.
#
# Roles: every force-model role exists. VW units are Vector names ("Unit_KiloMeterPerHour"),
# so each source names its unit. No ambient pressure on this bus (environment below is used).
# Force model clutch_torque: MO_Mom_Ist_Summe (actual engine torque) is the torque through the
# closed clutch; MO_Istgang is the engaged gear (value table of the same message 0x107 in
# opendbc's vw_mlb.dbc: 0 = no gear engaged, 1..6 = gear). Open clutch / neutral reads gear 0.
name: VW Golf VII 1.4 TSI 6MT
dbc: opendbc:vw_mqb

vehicle:
  name: VW Golf VII 1.4 TSI manual
  # width 1.799 m x height 1.452 m (VW Golf VII data) x 0.84 (usual passenger-car
  # approximation of the frontal area): 2.19 m^2.
  frontal_area_m2: 2.19
  # 205/55R16: unloaded radius 16*25.4/2 + 0.55*205 = 316 mm, dynamic ~3 % less.
  wheel_radius_m: 0.307
  # Approximate ratios of the 1.4 TSI's 6-speed manual (replace with your car's: the force
  # scales with i_gear * i_final).
  gear_ratios: [3.769, 1.958, 1.281, 0.975, 0.767, 0.644]
  final_drive_ratio: 3.647
  # J_red per gear (eq. 12): four wheels 2.8 kg m^2 + engine/flywheel ~0.15 kg m^2 * (i*i_f)^2.
  gear_inertia_kgm2: [31.1, 10.4, 6.1, 4.7, 4.0, 3.6]
  drivetrain_efficiency: 0.93   # manual transaxle incl. final drive
  driven_axle: front
  track_width_m: 1.55
  mass_min_kg: 1000            # curb mass (EU, with 75 kg driver) about 1270 kg
  mass_max_kg: 1900            # GVW about 1790 kg

force:
  model: clutch_torque

environment:
  air_temperature_k: 293.15
  air_pressure_pa: 101300

signals:
  clutch_torque: {message: Motor_11, signal: MO_Mom_Ist_Summe, unit: Nm}
  engine_speed: {message: Motor_12, signal: MO_Drehzahl_01, unit: rpm}
  gear: {message: Motor_04, signal: MO_Istgang}
  vehicle_speed: {message: ESP_21, signal: ESP_v_Signal, unit: km/h}
  # ESP_Laengsbeschl: the ESP's longitudinal accelerometer (it feels the grade, eq. 14).
  acceleration: {message: ESP_02, signal: ESP_Laengsbeschl, unit: m/s^2}
  wheel_speed_fl: {message: ESP_19, signal: ESP_VL_Radgeschw_02, unit: km/h}   # vorne links
  wheel_speed_fr: {message: ESP_19, signal: ESP_VR_Radgeschw_02, unit: km/h}
  wheel_speed_rl: {message: ESP_19, signal: ESP_HL_Radgeschw_02, unit: km/h}   # hinten links
  wheel_speed_rr: {message: ESP_19, signal: ESP_HR_Radgeschw_02, unit: km/h}
  brake:
    - {message: ESP_05, signal: ESP_Fahrer_bremst}    # driver brakes
    # The brake list is the list of "excluded while non-zero" flags: the clutch pedal switch
    # marks an open clutch even before MO_Istgang drops to 0.
    - {message: Motor_14, signal: MO_Kuppl_schalter}
  ambient_temperature: {message: Kombi_02, signal: KBI_Aussen_Temp_gef, unit: degC}

timeouts_s:
  default: 0.5
  ambient_temperature: 5.0

noise_std:
  clutch_torque: 5.0           # N m (1 N m resolution)
  vehicle_speed: 0.05          # m/s
  acceleration: 0.05           # m/s^2
  wheel_speed: 0.05            # m/s

estimator:
  method: tls

output:                          # this car's DBC has no MassEstimate: take it from canmass.dbc
  message: MassEstimate
  dbc: canmass
