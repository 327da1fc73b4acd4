# Shared physical parameters of the graph (shared/INTERFACE.md), SI units.
# One block for every node: `<node> --ros-args --params-file config/default.yaml`,
# `umd_graph --params-file config/default.yaml`. Node-specific parameters (estimator,
# kp, stall_timeout, ...) can go in a block named after the node, e.g. `umd_localizer:`.
/**:
  ros__parameters:
    sample_rate:          500.0       # [Hz] driver sample rate
    torque_constant:      0.0302      # [N*m/A] motor torque constant K_t
    rotor_inertia:        3.35e-05    # [kg*m^2] J = J_1 + J_2, rotor plus magnet
    viscous_friction:     2.0e-06     # [N*m*s] motor viscous friction B
    winding_resistance:   0.3         # [ohm] winding resistance R
    winding_inductance:   8.0e-05     # [H] winding inductance L
    rpm_moment:           22.0        # [A*m^2] dipole moment |M| of the rotating magnet
    umd_moment:           0.9         # [A*m^2] dipole moment |m| of the roller
    umd_radius:           0.006       # [m] roller radius
    fluid_viscosity:      0.97        # [Pa*s] dynamic viscosity eta of the fluid
    slip_factor:          0.000176    # [m/rad] a in v = a*omega_roller
    film_thickness:       1.0e-05     # [m] fluid film between roller and wall, delta of eqs. 13/16
    gap:                  0.12        # [m] known gap p_z between magnet centre and line of travel
    umd_initial_position: 0.0         # [m] p_y at start, where it is known
    observer_cutoff:      50.0        # [rad/s] DOB cut-off frequency g
    # The drive's friction and cogging, which the observer subtracts (0 / absent: none).
    # Write them with `umd_calibrate --out rig.yaml` on a run without the roller (docs/calibration.md).
    coulomb_friction:            0.0  # [N*m] T_c, mean of both directions
    coulomb_friction_asymmetry:  0.0  # [N*m] (T_c+ - T_c-)/2: T_c + this forward, T_c - this backward
    # cogging_harmonics: [a1, b1, a2, b2, ...]  # [N*m] sum a_k cos(k theta) + b_k sin(k theta)
