# compensation designed by rwdither design for the embedded paper wheel: objective p95 of the peak
# roll error over 32 dispersed runs (seed 1; wheel.alpha {'uniform': [0.95, 0.999]}, wheel.beta1_per_nm_rad {'relative': 0.3}, wheel.beta2_nm {'relative': 0.03}, wheel.viscous_nm_s_rad {'relative': 0.03})
# p95 3.201 arcsec, median 1.673, max 3.563
# reproduce: rwdither design --dispersions identified --n 32 --trials 24 --generation 4 --seed 1 --write-config configs/robust.yaml
# cases: robust = the design; offset_dither = the same design (the bench's default
# zero-crossing case); uncompensated for comparison.
wheel:
  inertia_kg_m2: 0.043
  viscous_nm_s_rad: 0.009
  beta1_per_nm_rad: 12200.0
  beta2_nm: 0.014
  alpha: 0.98
  signum_rate_unit: rpm
  friction_model: dahl
  coulomb_smoothing_rad_s: 0.001
  motor_torque_limit_nm: 0.5
  max_speed_rpm: 6000.0
tach:
  magnitude_bits: 12
  full_scale_rpm: 6000.0
  quantization: truncate
vehicle:
  inertia_kg_m2:
  - 4616.0
  - 2626.0
  - 3155.0
  orbit_rate_rad_s: 0.001059
  mode_frequency_rad_s: 0.25
  mode_frequency_basis: free
  mode_damping: 0.002
  mode_coupling_sqrt_kg_m2:
  - 34.9
  - 10.0
  - 2.4
  gravity_gradient: false
controller:
  rate_hz: 5.0
  bandwidth_rad_s: 0.15
  damping_ratio: 0.7
  integral_time_s: 60.0
  gyroscopic_ff: true
  torque_limit_nm: 0.5
  tach_timeout_s: 0.5
  command_delay: none
compensation:
  wheels:
  - true
  - true
  - true
  viscous_ff: true
  viscous_nm_s_rad: 0.009
  coulomb_ff: true
  coulomb_nm: 0.014
  offset: true
  offset_nm: 0.013125699811239787
  window_rad_s: 0.14756236487720975
  rate_estimator: true
  sign_rule: estimate
  dither: false
  dither_amplitude_nm: 0.014
  dither_freq_rad_s: 22.0
  dither_placement: electronics
plant:
  dt_s: 0.02
sensors:
  attitude_noise_rad: 0.0
  rate_noise_rad_s: 0.0
  attitude_quantum_rad: 0.0
  tach_noise_rad_s: 0.0
  seed: 1
scenario:
  duration_s: 1500.0
  t0_s: 0.0
  wheel_speed_rpm:
  - 200.0
  - 200.0
  - 0.0
  initial_attitude_error_rad:
  - 0.0
  - 0.0
  - 0.0
  initial_rate_error_rad_s:
  - 0.0
  - 0.0
  - 0.0
cases:
  uncompensated:
    compensation:
      coulomb_ff: false
      offset: false
      dither: false
  robust: {}
  offset_dither: {}
