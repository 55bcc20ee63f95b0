# The ideal robot, the estimator's twin: Chen & Tomizuka 2014 §V-B, the FANUC M-16iB/20
# (elastic joints) on a 10 cm x 10 cm square in the base Y-Z plane at a peak TCP speed of
# 1 m/s, tool pointing down, under a motor-side decoupled PD controller with rigid-model
# feed-forward. Sensors: motor encoders, motor torque, end-effector accelerometer. 5.512 s in
# all, like the paper's run. The simulated robot IS the nominal model (no errors): for
# derivation checks and unit tests. The `realistic` scenario is this one plus drawn errors.
# Every field is optional (defaults in the dataclasses); unknown keys are refused.
robot:
  model: fanuc_m16ib20          # drives: the model's drives.yaml
  time_step: 0.001
  friction_velocity_scale: 0.02
sensors:
  encoder:
    counts_per_revolution: 1000000
    rate_hz: 1000.0
  torque:
    noise_std: 0.0
    rate_hz: 1000.0
  ee_accel:
    enabled: true
    body: link_6
    xyz: [0.1, 0.0, 0.05]
    rpy: [0.0, 0.0, 0.0]
    noise_density: 0.004903325  # 0.5 mg/sqrt(Hz) (ADIS16400)
    bias: [0.02, -0.015, 0.03]  # residual after calibration, ~2-3 mg (ADIS16400 class)
    range: 176.5197             # 18 g
    anti_alias_hz: 0.0
    anti_alias_order: 2
    rate_hz: 1000.0
trajectory:
  center: [1.0, 0.0, 0.9]       # p_WC [m]: in front of the robot, wrist at 72 % of its reach
  side: 0.1
  max_speed: 1.0
  static_time: 0.5              # rest for the KKF initialisation (Remark 1)
  corner_dwell: 1.0
  final_hold: 1.262             # residual vibration; makes the run 5.512 s
  tool_rpy_deg: [0.0, 90.0, 0.0]   # tool (+x of link_6) pointing down
  tool_frame: tcp
  seed_q: [0.0, 0.0, 0.0, 0.0, -1.5707963267948966, 0.0]
  # calibration_move: joint-space moves after the path, for `calibrate` (none here;
  # `simulate --calibration-move` appends the default, control/trajectory.py)
controller:
  rate_hz: 1000.0
  bandwidth_hz: [10.0]          # position loop, all joints
  damping_ratio: [1.0]
  integral_hz: 0.0
  velocity_filter_hz: 0.0
  feedforward: true
  deflection_compensation: true
  friction_velocity_scale: 0.02
  torque_limit: []
seed: 0
