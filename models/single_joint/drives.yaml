# Single elastic joint (resonance test). Free-motor two-mass mode:
#   omega = sqrt(K_J (1/J_l + 1/(N^2 J_m))) = sqrt(1e4 (1/1.2 + 1/1.0)) = 135.4 rad/s (21.5 Hz),
#   envelope decay rate sigma = D_J (1/J_l + 1/(N^2 J_m)) / 2 = 3.67 1/s (zeta = 2.7 %).
# No friction, no motor or load damping. Units: SI, rad.
gear_ratio:      [100.0]
motor_inertia:   [1.0e-4]
motor_damping:   [0.0]
motor_coulomb:   [0.0]
joint_stiffness: [1.0e4]
joint_damping:   [4.0]
load_damping:    [0.0]
load_coulomb:    [0.0]
