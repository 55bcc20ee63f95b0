# FANUC M-16iB/20 drive parameters: the *nominal* model (what the controller and every
# estimator use; a realistic scenario's truth is these values with drawn errors applied).
# One entry per joint, J1..J6. Units: SI, rad. Motor-side values at the motor (before the
# gear), load-side values at the link. Reasoning, sources and the modes: README.md
# (reproduce the modes with `python -m drake_jointest.plant.modes fanuc_m16ib20`).
#
# Identified against the paper's own data: Chen & Tomizuka 2014, Table I, Motor
# row (TCP RMS errors of N⁻¹q_m when coming to a stop after the 10 cm square at 1 m/s, real
# robot): 0.737 mm, 56.348 mm/s, 4034.607 mm/s². Four scale factors on the earlier
# order-of-magnitude values, a coarse grid then a refine (the square_path scenario, the
# estimator's twin, Motor method only):
#   K_J(J1) x 0.8, K_J(J2, J3) x 4, J_m(J1-J3) x 4, D_J(J1-J3) = 2 ζ √(K_J M_l[i,i](home))
#   with ζ = 2 %; N, friction and the wrist (J4-J6) unchanged.
# Achieved Motor row: 1.030 mm, 46.7 mm/s, 3293 mm/s² = 1.40 / 0.83 / 0.82 x the paper's.
# The position error is mostly the J1 lag while decelerating (0.87 mm; the J2/J3 gravity sag
# is 0.15 and 0.31 mm), and a softer or stiffer J1 moves all three together (README.md: the
# grid and the trade-off).
# Resulting modes: locked-motor 14.5, 19.9, 37.1, 80.1, 81.2, 154.7 Hz at home and
# 11.5, 22.9, 35.5, 54.9, 60.2, 107.0 Hz at the square posture (J1 at 11.5 Hz there: the
# paper's Motor row implies a ringing near 11-12 Hz, acc/vel = 72 rad/s, vel/pos = 76 rad/s);
# highest mode 156 Hz (J6), ω·h = 0.98 < 2 at h = 1 ms.
gear_ratio:      [150.0, 160.0, 120.0, 80.0, 80.0, 50.0]
motor_inertia:   [4.8e-3, 4.8e-3, 2.1e-3, 2.6e-4, 2.6e-4, 2.6e-4]   # J_m [kg m^2]
motor_damping:   [2.0e-3, 2.0e-3, 1.0e-3, 5.0e-4, 5.0e-4, 5.0e-4]   # D_m [N m s/rad]
motor_coulomb:   [0.25, 0.25, 0.12, 0.05, 0.05, 0.04]               # F_mc [N m]
joint_stiffness: [1.6e5, 1.4e6, 3.6e5, 2.5e4, 2.5e4, 1.0e4]          # K_J [N m/rad]
joint_damping:   [70.0, 380.0, 80.0, 6.0, 7.5, 1.5]                  # D_J [N m s/rad]
load_damping:    [5.0, 5.0, 2.0, 0.2, 0.2, 0.05]                     # D_l [N m s/rad]
load_coulomb:    [5.0, 5.0, 2.0, 0.5, 0.5, 0.2]                      # F_lc [N m]
# Rated motor torque: the magnitudes of αiS-class servo motors, F_mc / 0.025 (Coulomb
# friction ≈ 2-3 % of rated, README.md); the scale of the torque sensor's errors.
rated_torque:    [10.0, 10.0, 4.8, 2.0, 2.0, 1.6]                    # [N m] at the motor
