# Column map of a CSV export with one IMU per link of the FANUC M-16iB/20 (Wang, Chen &
# Tomizuka 2013): the encoders and motor torques at 1 kHz, each IMU's 3-axis gyro in deg/s and
# 3-axis accelerometer in g, held between the IMUs' 75 Hz samples, and the IMU board's sample
# counter. The mounts are the nominal ones of drake_jointest/station/scenarios/realistic_imu.yaml
# (z on the joint axis, a 0.1 m lever arm normal to it). Every key: docs/column_map.md;
# tests/test_logs_csv_imus.py imports a simulated arm's export with this map.
#
#   drake-jointest import --csv arm.csv --columns docs/examples/link_imus.yaml --out arm.npz
#   drake-jointest estimate --log arm.npz --methods EKF+Motor --out est.npz
model: fanuc_m16ib20
time_column: t_s
sample_rate_hz: 1000
accel_mount: {body: link_6, xyz_m: [0.1, 0.0, 0.05], rpy_rad: [0.0, 0.0, 0.0]}
channels:
  motor_position: {columns: [qm1, qm2, qm3, qm4, qm5, qm6], unit: rad}   # at the motors
  motor_torque: {columns: [tau1, tau2, tau3, tau4, tau5, tau6], unit: N*m}
  ee_accel: {columns: [ee_ax, ee_ay, ee_az], unit: m/s^2}
link_imus:
  rate_hz: 75                   # checked against the counter (5 %); 0: measured from it
  sample_column: imu_seq        # the rows holding a new IMU sample are where it changes
  sample_marker: counter        # or flag: 1 on those rows, 0 elsewhere
  sample_wrap: 0                # the counter's modulus if it wraps (16 bits: 65536); 0: never
  imus:                         # IMU i: link_gyro column i (its z axis), link_accel 3i..3i+2
    - gyro: {columns: [imu1_gx, imu1_gy, imu1_gz], unit: deg/s}
      accel: {columns: [imu1_ax, imu1_ay, imu1_az], unit: g}
      mount: {body: link_1, xyz_m: [0.1, 0.0, 0.0], rpy_rad: [0.0, 0.0, 0.0]}
    - gyro: {columns: [imu2_gx, imu2_gy, imu2_gz], unit: deg/s}
      accel: {columns: [imu2_ax, imu2_ay, imu2_az], unit: g}
      mount: {body: link_2, xyz_m: [0.1, 0.0, 0.0], rpy_rad: [-1.5707963267948966, 0.0, 0.0]}
    - gyro: {columns: [imu3_gx, imu3_gy, imu3_gz], unit: deg/s}
      accel: {columns: [imu3_ax, imu3_ay, imu3_az], unit: g}
      mount: {body: link_3, xyz_m: [0.1, 0.0, 0.0], rpy_rad: [1.5707963267948966, 0.0, 0.0]}
    - gyro: {columns: [imu4_gx, imu4_gy, imu4_gz], unit: deg/s}
      accel: {columns: [imu4_ax, imu4_ay, imu4_az], unit: g}
      mount: {body: link_4, xyz_m: [0.0, 0.0, 0.1], rpy_rad: [0.0, -1.5707963267948966, 0.0]}
    - gyro: {columns: [imu5_gx, imu5_gy, imu5_gz], unit: deg/s}
      accel: {columns: [imu5_ax, imu5_ay, imu5_az], unit: g}
      mount: {body: link_5, xyz_m: [0.1, 0.0, 0.0], rpy_rad: [1.5707963267948966, 0.0, 0.0]}
    - gyro: {columns: [imu6_gx, imu6_gy, imu6_gz], unit: deg/s}
      accel: {columns: [imu6_ax, imu6_ay, imu6_az], unit: g}
      mount: {body: link_6, xyz_m: [0.0, 0.0, 0.1], rpy_rad: [0.0, -1.5707963267948966, 0.0]}
