# Column map of docs/examples/controller_export.csv: a typical industrial controller's trace
# export (';'-separated, decimal commas, joint-side angles in degrees, motor currents in A,
# a tool accelerometer in g). Every key: docs/column_map.md.
#
#   drake-jointest import --csv docs/examples/controller_export.csv \
#       --columns docs/examples/controller_export.yaml --out robot.npz
#   drake-jointest estimate --log docs/examples/controller_export.csv \
#       --columns docs/examples/controller_export.yaml --out est.npz
model: fanuc_m16ib20            # gear ratios (side: joint), joint limits, rated torques
delimiter: ";"                  # or "auto": the one the header line holds most of
decimal: ","                    # or "auto": "1,25" cells with a non-comma delimiter
time_column: timestamp_us
time_unit: us                   # s | ms | us | ns | counter (with clock_rate_hz, clock_wrap)
sample_rate_hz: 1000            # the trace's configured rate: a mismatch is refused at load
rated_torque_nm: [10.0, 10.0, 4.8, 2.0, 2.0, 1.6]   # motor ratings (data sheet), N m
accel_mount:                    # where the accelerometer's frame S sits: X_BS in body B
  body: link_6
  xyz_m: [0.1, 0.0, 0.05]
  rpy_rad: [0.0, 0.0, 0.0]
channels:
  motor_position:
    columns: [J1_pos_deg, J2_pos_deg, J3_pos_deg, J4_pos_deg, J5_pos_deg, J6_pos_deg]
    unit: deg
    side: joint                 # the controller logs link angles: x N to the motor side
    offset: [0.0, 90.0, 0.0, 0.0, 0.0, 0.0]   # raw units: the controller's J2 zero is 90 deg
    sign: [1, 1, -1, 1, 1, 1]   # J3 counts the other way round than the model
  motor_torque:
    columns: [J1_cur_A, J2_cur_A, J3_cur_A, J4_cur_A, J5_cur_A, J6_cur_A]
    unit: A
    torque_constant_nm_per_a: [0.9, 0.9, 0.6, 0.35, 0.35, 0.3]   # K_t per motor, N m/A
  ee_accel:
    columns: [acc_x_g, acc_y_g, acc_z_g]
    unit: g
    sign: [1, -1, 1]            # the sensor's y axis is mounted flipped
