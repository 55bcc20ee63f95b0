# Planar 2-link arm drive parameters (test model). Locked-motor modes about 6.1 and 29 Hz at
# q = 0, 4 and 9 % damping (see drake_jointest.plant.modes). Units: SI, rad.
gear_ratio:      [100.0, 100.0]
motor_inertia:   [5.0e-4, 2.0e-4]     # J_m [kg m^2]
motor_damping:   [1.0e-3, 5.0e-4]     # D_m [N m s/rad]
motor_coulomb:   [0.05, 0.02]         # F_mc [N m]
joint_stiffness: [5.0e3, 2.0e3]       # K_J [N m/rad]
joint_damping:   [12.0, 1.0]          # D_J [N m s/rad]
load_damping:    [0.5, 0.2]           # D_l [N m s/rad]
load_coulomb:    [0.5, 0.2]           # F_lc [N m]
rated_torque:    [2.0, 0.8]           # [N m] at the motor: F_mc / 0.025, the FANUC model's rule
