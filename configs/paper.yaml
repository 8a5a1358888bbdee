# The paper's zero-crossing scenario (Stetson 1993, Figs. 5-7): Table 2 vehicle, three Table 1 wheels.
# Every field is required; docs/physics.md explains each choice the paper leaves open.

wheel:                         # Table 1, GE small reaction wheel
  inertia_kg_m2: 0.043
  viscous_nm_s_rad: 0.009
  beta1_per_nm_rad: 12200.0
  beta2_nm: 0.014
  alpha: 0.98                  # with w in rpm: reproduces the 8 s coast-down decay (docs/physics.md)
  signum_rate_unit: rpm
  friction_model: dahl         # sign-preserving Dahl form (Eq. 3 as printed: dahl_literal)
  coulomb_smoothing_rad_s: 0.0001  # coulomb option only: tanh width (docs/physics.md, Coulomb option)
  # Table 1's D makes 0.19-0.27 N-m of drag at the scenario's 200-283 rpm, above a 0.14 N-m motor.
  # The paper's vehicle run cannot have had both; the scenario keeps D (it sets the eigenvalues)
  # and sizes the motor for the drag (docs/physics.md, "Drag at speed").
  motor_torque_limit_nm: 0.5
  max_speed_rpm: 6000.0
  beta2_drift: 0.0             # ageing over the run (simulated plant only; the Monte Carlo set `drift`)
  viscous_drift: 0.0

tach:                          # 12 bits magnitude + sign over +/-6000 rpm: 1 LSB = 0.1534 rad/s
  magnitude_bits: 12
  full_scale_rpm: 6000.0
  quantization: truncate

vehicle:                       # Table 2
  inertia_kg_m2: [4616.0, 2626.0, 3155.0]
  orbit_rate_rad_s: 0.001059
  mode_frequency_rad_s: 0.25
  mode_frequency_basis: free
  mode_damping: 0.002
  mode_coupling_sqrt_kg_m2: [34.9, 10.0, 2.4]
  gravity_gradient: false

controller:
  rate_hz: 5.0
  bandwidth_rad_s: 0.15        # the uncompensated case then sticks ~30 s as in Fig. 5 (docs/physics.md)
  damping_ratio: 0.7
  integral_time_s: 60.0
  gyroscopic_ff: true
  torque_limit_nm: 0.5
  tach_timeout_s: 0.5
  command_delay: none

compensation:                  # the compensated baseline; cases below switch parts off
  wheels: [true, true, true]
  viscous_ff: true
  viscous_nm_s_rad: 0.009
  coulomb_ff: true             # beta2*sign(tach) outside the window (0 while the tach reads 0)
  coulomb_nm: 0.014
  offset: true
  offset_nm: 0.014             # C1 = beta2
  window_rad_s: 0.1534         # one tach LSB
  rate_estimator: false        # beyond the paper: rate estimate inside the window (docs/physics.md)
  sign_rule: command
  dither: true
  dither_amplitude_nm: 0.014   # C2 = beta2
  dither_freq_rad_s: 22.0      # 3 x the rest frequency
  dither_placement: electronics
  adaptive:                    # beyond the paper: learn beta2 and D in flight (docs/adaptive.md); case adaptive
    enabled: false
    block_s: 10.0              # one measurement: J dw over >= 10 s (a 12-bit count every ~5 s on the ramp)
    drift_sd_rel_per_hour: 0.25  # forgetting: beta2 and D random walks of 25 % per sqrt(hour) (a 30 % drift over
                                 # 1,500 s is 2 sigma; docs/adaptive.md)
    prior_sd_rel: 0.3          # 1-sigma of coulomb_nm and viscous_nm_s_rad: the starting covariance
    min_rate_rad_s: 0.4602     # 3 tach LSBs: learn only while sliding, well outside the window
    coulomb_min_nm: 0.007      # bounds: 0.5-2 x the configured values
    coulomb_max_nm: 0.028
    viscous_min_nm_s_rad: 0.0045
    viscous_max_nm_s_rad: 0.018
    converged_sd_rel: 0.05      # ADAPT_CONVERGED once both 1-sigma < 5 % (conservative: docs/adaptive.md)
    on_fault: hold

plant:
  dt_s: 0.02                   # RK4; convergence table in docs/physics.md (tests/test_vehicle.py)

sensors:                       # off by default so runs repeat exactly
  attitude_noise_rad: 0.0
  rate_noise_rad_s: 0.0
  attitude_quantum_rad: 0.0
  tach_noise_rad_s: 0.0
  seed: 1

scenario:
  duration_s: 1500.0
  t0_s: 0.0
  wheel_speed_rpm: [200.0, 200.0, 0.0]
  initial_attitude_error_rad: [0.0, 0.0, 0.0]
  initial_rate_error_rad_s: [0.0, 0.0, 0.0]

cases:
  uncompensated:                # no coulomb compensation at all (viscous drag FF stays on)
    compensation: {coulomb_ff: false, offset: false, dither: false}
  offset:                       # coulomb FF at speed + offset C1 inside the window
    compensation: {offset: true, dither: false}
  offset_dither:
    compensation: {offset: true, dither: true, dither_placement: electronics}
  offset_dither_fsw:
    compensation: {offset: true, dither: true, dither_placement: fsw}
  adaptive:                     # beyond the paper: configs/robust.yaml's design (case robust) with the coulomb
    compensation:               # level, C1 (0.94 of it) and D learned in flight (docs/adaptive.md)
      offset_nm: 0.013125699811239787
      window_rad_s: 0.14756236487720975
      rate_estimator: true
      sign_rule: estimate
      dither: false
      adaptive: {enabled: true}
