# FANUC M-16iB/20 drive parameters (simulated "true" robot). One entry per joint, J1..J6.
# Order-of-magnitude estimates for a 20 kg-payload arm (not identified on a real robot); the
# reasoning, sources and the resulting modes are in README.md (reproduce them with
# `python -m drake_jointest.plant.modes fanuc_m16ib20`).
# Units: SI, rad. Motor-side values at the motor (before the gear), load-side at the link.
gear_ratio:      [150.0, 160.0, 120.0, 80.0, 80.0, 50.0]
motor_inertia:   [1.2e-3, 1.2e-3, 5.3e-4, 2.6e-4, 2.6e-4, 2.6e-4]   # J_m [kg m^2]
motor_damping:   [2.0e-3, 2.0e-3, 1.0e-3, 5.0e-4, 5.0e-4, 5.0e-4]   # D_m [N m s/rad]
motor_coulomb:   [0.25, 0.25, 0.12, 0.05, 0.05, 0.04]               # F_mc [N m]
joint_stiffness: [2.0e5, 3.5e5, 9.0e4, 2.5e4, 2.5e4, 1.0e4]          # K_J [N m/rad]
joint_damping:   [220.0, 450.0, 95.0, 6.0, 7.5, 1.5]                 # D_J [N m s/rad]
load_damping:    [5.0, 5.0, 2.0, 0.2, 0.2, 0.05]                     # D_l [N m s/rad]
load_coulomb:    [5.0, 5.0, 2.0, 0.5, 0.5, 0.2]                      # F_lc [N m]
