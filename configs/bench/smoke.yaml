# The CI suite: the smoke grid (2 tasks x 2 holonomic sensors, a tiny network), one point per
# split and the cheap methods. It checks the bench end to end in well under 2 minutes on 2 cores;
# its numbers mean nothing about the method (the smoke grid is trained for seconds).
suite: smoke
version: 1
description: "End-to-end check of the bench on the smoke grid; not a measurement."
episodes: 16
grids:
  smoke: smoke
families:
  sensor_bias: "constant offset of the position reading"
  latency: "readings arrive late"
methods:
  - {name: p_rho, adapter: none}
  - {name: calibration, adapter: calibration}
  - {name: online, identifier: online}
  - {name: no_hardware, variant: no_hardware}
  - {name: sb3_scratch, baseline: sb3_scratch, options: {budget: 1536}}
scenarios:
  - {name: bias_in, family: sensor_bias, split: interpolation, grid: smoke, base: new, robot: {sensor: {bias: [0.3, 0.0]}}}
  - {name: bias_out, family: sensor_bias, split: extrapolation, grid: smoke, base: new, robot: {sensor: {bias: [1.0, 0.3]}}}
  - {name: late_1, family: latency, split: extrapolation, grid: smoke, base: new, robot: {sensor: {latency: 1}}}
