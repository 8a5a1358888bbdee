# Monte Carlo dispersions (rwdither montecarlo, rwdither design; docs/montecarlo.md).
#
# Each set maps a config path ("section.key", or "section.key[i]" for one element of a list) to a
# distribution, drawn independently for every run from a seed derived from --seed and the run's index:
#   {relative: f}          nominal * U(1 - f, 1 + f)
#   {scale: [lo, hi]}      nominal * U(lo, hi)          (e.g. beta2 growing with age: [1.0, 1.5])
#   {uniform: [lo, hi]}    U(lo, hi)
#   {normal: sd}           nominal + N(0, sd)
#   {choice: [a, b, ...]}  one of the values, equally likely (integers stay integers)
# The nominal is the value in the config (after the case). Dispersions act on the simulated truth
# (wheel, vehicle, sensors, initial state); the flight code's compensation keeps its designed values,
# except where a dispersion names a compensation key itself. All three wheels of one vehicle share
# the wheel table, so the friction spread is between the vehicles of the population.
# A config file may carry its own `montecarlo: {dispersions: {...}}` section; --vary overrides one path.

montecarlo:
  sets:
    # friction uncertainty of one wheel design across units, temperature and age (the goal population)
    wheel:
      wheel.beta2_nm: {relative: 0.20}
      wheel.viscous_nm_s_rad: {relative: 0.20}
      wheel.beta1_per_nm_rad: {relative: 0.30}
      wheel.alpha: {uniform: [0.95, 0.999]}
    # ageing wheels: the `wheel` spread, and beta2 and D changing linearly over the run by up to +-30 % end
    # to end (wheel.beta2_drift, wheel.viscous_drift: the simulated plant's friction is not constant;
    # the flight code's configured values stay those of the run's start)
    drift:
      wheel.beta2_nm: {relative: 0.20}
      wheel.viscous_nm_s_rad: {relative: 0.20}
      wheel.beta1_per_nm_rad: {relative: 0.30}
      wheel.alpha: {uniform: [0.95, 0.999]}
      wheel.beta2_drift: {uniform: [-0.3, 0.3]}
      wheel.viscous_drift: {uniform: [-0.3, 0.3]}
    # after identification (rwdither identify: beta2 and D to ~1 %; docs/montecarlo.md): beta2 and D
    # within +-3 % (identification error and some drift), beta1 and alpha as uncertain as ever
    identified:
      wheel.beta2_nm: {relative: 0.03}
      wheel.viscous_nm_s_rad: {relative: 0.03}
      wheel.beta1_per_nm_rad: {relative: 0.30}
      wheel.alpha: {uniform: [0.95, 0.999]}
    # everything the population can vary
    full:
      wheel.beta2_nm: {relative: 0.20}
      wheel.viscous_nm_s_rad: {relative: 0.20}
      wheel.beta1_per_nm_rad: {relative: 0.30}
      wheel.alpha: {uniform: [0.95, 0.999]}
      tach.magnitude_bits: {choice: [12, 13, 14]}
      sensors.tach_noise_rad_s: {uniform: [0.0, 0.02]}
      scenario.wheel_speed_rpm[0]: {relative: 0.10}
      scenario.wheel_speed_rpm[1]: {relative: 0.10}      # moves the crossing time and its phase
      controller.rate_hz: {choice: [2.0, 3.0, 4.0, 5.0]}
      vehicle.mode_frequency_rad_s: {relative: 0.20}
      vehicle.mode_damping: {uniform: [0.001, 0.01]}
      sensors.attitude_noise_rad: {uniform: [0.0, 1.0e-7]}
      sensors.rate_noise_rad_s: {uniform: [0.0, 1.0e-8]}
  default: wheel
