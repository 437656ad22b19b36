# Import map for the DLR ATTAS flight-test CSVs (fAttasElv1.csv, fAttasElv2.csv):
#   flight-state-estimator import fAttasElv1.csv --map config/import/attas.yaml --out attas1
# Format: docs/guide/import.md. The data set's own channel names and units; body axes FRD
# (x forward, y right, z down); AXCG..AZCG are specific force (level flight: AZCG ~ -9.8).
#
# Installation the estimator needs (replay/node parameters, not part of the import):
#   noseboom (alpha, beta vanes; airspeed) relative to the accelerometer package, body FRD:
#     r = (13.080 - (-1.010), -0.010 - 0.886, -0.027 - 0.103) m = (14.090, -0.896, -0.130) m FRD
#     -> in FLU: air_data_position.x:=14.09  air_data_position.y:=0.896  air_data_position.z:=0.130
#   local gravity: gravity:=9.80 (m/s^2)
#   flight-state-estimator replay attas1 --out attas1_out -p gravity:=9.8 \
#     -p air_data_position.x:=14.09 -p air_data_position.y:=0.896 -p air_data_position.z:=0.130
time: {column: T, unit: s, t0: 1700000000.0}   # stamp = t0 + T (UNIX s of T = 0)
frame: frd
imu:
  ax: {column: AXCG, unit: m/s^2}
  ay: {column: AYCG, unit: m/s^2}
  az: {column: AZCG, unit: m/s^2}
  p: {column: PRGX, unit: deg/s}
  q: {column: QRGY, unit: deg/s}
  r: {column: RRGZ, unit: deg/s}
air_data:
  V: {column: VTASCG, unit: m/s}
  alpha: {column: ALCG, unit: deg}
  beta: {column: BECG, unit: deg}
altitude:
  h: {column: HQNH, unit: ft}
attitude:
  phi: {column: PHI, unit: deg}
  theta: {column: THE, unit: deg}
  psi: {column: PSI, unit: deg}
