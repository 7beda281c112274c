# The ideal plant: exact sensors, the command applied as sent, the plant identical to the nominal
# model the controllers use, no payload, no random pushes. Today's plant, bit for bit; the default.
#
# Scenario file format: panda_bench_sim/scenario.py (module docstring). Sections, all optional:
#   sensors:   position_noise_std, velocity_noise_std, position_resolution, velocity_estimate: {cutoff_hz}
#   actuation: delay_ticks, torque_rate_limit, torque_noise_std
#   mismatch:  mass_scale, com_scale, inertia_scale (+ _range: drawn ±fraction), friction_scale, damping_scale
#   payload:   mass, com, inertia: {ixx, iyy, izz, ixy, ixz, iyz}, known
#   pushes:    count, links, force: [min, max], duration: [min, max], window: [start, end], direction
#   initial_offset: rad (uniform ± per joint)
# Unknown keys are errors; every draw comes from the run's seed (--seed), one stream per purpose.
description: ideal plant (exact sensors and actuation, nominal model, no payload)
