# The standard cross-hardware transfer suite. Cite it as "bullet-transfer bench standard v2"
# with its digest (index.html, summary.json: suite_digest), which changes with any edit of this
# file or of a grid config it names. Adding or changing a scenario is a new version.
#
# Three pretraining grids (each pretrained once per seed, shared by every method):
#   paper  configs/paper.yaml: 4 goals x 4 holonomic sensor biases (the paper's Tables II, III)
#   mixed  configs/mixed_extended.yaml: 4 goals x 3 biases x {holonomic, differential}
#   husky  configs/husky_grid.yaml: 4 goals x 3 biases x {the shipped differential robot with its
#          drive weakened by a random 0-35 % each episode, pybullet_data's Husky}
# The actuator and body scenarios are on both the mixed grid, which never varied the drive or
# pretrained the Husky, and the husky grid, which did: the table shows what a grid must have
# trained for a method to carry such a robot.
# Every scenario is a robot no grid trained on. Its split is checked against its grid
# (bench/split.py): interpolation only where the grid spans every value of the robot; a value
# the grid never varied (noise, faults, gain, mass, friction, another body) is extrapolation.
# The costly columns run on the paper grid only (sb3_scratch: a fresh PPO per robot and seed;
# no_hardware and oracle: a pretraining of their own per seed).
suite: standard
version: 2
description: "Sensor, fault, actuator, drive, body and dynamics changes, on the paper grid, the mixed-drive grid and the husky grid."
episodes: 100
grids:
  paper: paper
  mixed: mixed_extended
  husky: husky_grid
families:
  sensor_bias: "constant offset of the position reading (the paper's axis)"
  noise: "noisier or correlated position noise (pretrained: 0.5 I)"
  heading_bias: "constant heading offset of a differential robot's compass"
  scale_error: "readings scaled by (1 + e)"
  latency: "readings arrive k control steps late"
  dropout: "a reading repeats the previous one with probability p"
  drift: "a random-walk drift added to the readings"
  actuator: "weaker or stronger drive (gain) and another top speed"
  drive: "another drive kind than the robot's grid trained on, or the same kind at a new sensor"
  body: "pybullet_data's Husky, a 50 kg four-wheel skid steer (the mixed grid never pretrained it; the husky grid did, at other sensors)"
  dynamics: "heavier or lighter robot (body.mass_scale), slippery ground (body.ground_friction)"
methods:
  - {name: p_rho, adapter: none}                 # the paper's method: a new z_e, everything frozen
  - {name: calibration, adapter: calibration}    # online identification + reading offset, then p_rho if needed
  - {name: finetune, adapter: finetune}          # every network trained on the robot (forgets)
  - {name: online, identifier: online}           # first episode, z_e from the sensor stream, nothing trained
  - {name: descriptor, identifier: descriptor}   # first episode, the whole hardware descriptor read, nothing trained
  - {name: cem, identifier: cem}                 # cross-entropy search over z_e on the return
  - {name: q_pooling, identifier: q_pooling}     # inference network's pooled estimate
  - {name: no_hardware, variant: no_hardware, grids: [paper]}   # a task-only policy over all sensors
  - {name: oracle, variant: oracle, grids: [paper]}             # the true bias as z_e: an upper bound
  - {name: sb3_scratch, baseline: sb3_scratch, grids: [paper]}  # SB3 PPO from scratch, the transfer's budget
scenarios:
  # --- sensor bias (paper grid: biases (0,0), (1,0), (0,1), (1,1))
  - {name: bias_0.75, family: sensor_bias, split: interpolation, grid: paper, base: sensor4}
  - {name: bias_0.25_0.6, family: sensor_bias, split: interpolation, grid: paper, base: sensor4, robot: {sensor: {bias: [0.25, 0.6]}}}
  - {name: bias_1.5, family: sensor_bias, split: extrapolation, grid: paper, base: sensor4, robot: {sensor: {bias: [1.5, 1.5]}}}
  - {name: bias_-0.5_0.5, family: sensor_bias, split: extrapolation, grid: paper, base: sensor4, robot: {sensor: {bias: [-0.5, 0.5]}}}
  # --- noise
  - {name: noise_1.0, family: noise, split: extrapolation, grid: paper, base: sensor4, robot: {sensor: {covariance: [[1.0, 0.0], [0.0, 1.0]]}}}
  - {name: noise_correlated, family: noise, split: extrapolation, grid: paper, base: sensor4, robot: {sensor: {covariance: [[0.5, 0.35], [0.35, 0.5]]}}}
  # --- heading bias (mixed grid: differential robots at heading bias 0)
  - {name: heading_0.15, family: heading_bias, split: extrapolation, grid: mixed, base: diff_new, robot: {sensor: {heading_bias: 0.15}}}
  - {name: heading_-0.3, family: heading_bias, split: extrapolation, grid: mixed, base: diff_new, robot: {sensor: {heading_bias: -0.3}}}
  # --- sensor faults the env models (paper grid)
  - {name: scale_0.1, family: scale_error, split: extrapolation, grid: paper, base: sensor4, robot: {sensor: {scale_error: 0.1}}}
  - {name: scale_-0.2, family: scale_error, split: extrapolation, grid: paper, base: sensor4, robot: {sensor: {scale_error: -0.2}}}
  - {name: latency_1, family: latency, split: extrapolation, grid: paper, base: sensor4, robot: {sensor: {latency: 1}}}
  - {name: latency_3, family: latency, split: extrapolation, grid: paper, base: sensor4, robot: {sensor: {latency: 3}}}
  - {name: dropout_0.2, family: dropout, split: extrapolation, grid: paper, base: sensor4, robot: {sensor: {dropout: 0.2}}}
  - {name: dropout_0.5, family: dropout, split: extrapolation, grid: paper, base: sensor4, robot: {sensor: {dropout: 0.5}}}
  - {name: drift_0.02, family: drift, split: extrapolation, grid: paper, base: sensor4, robot: {sensor: {drift_std: 0.02}}}
  - {name: drift_0.05, family: drift, split: extrapolation, grid: paper, base: sensor4, robot: {sensor: {drift_std: 0.05}}}
  # --- actuators
  - {name: gain_0.7, family: actuator, split: extrapolation, grid: mixed, base: diff_new, robot: {actuator: {gain: 0.7}}}
  - {name: gain_1.4, family: actuator, split: extrapolation, grid: mixed, base: diff_new, robot: {actuator: {gain: 1.4}}}
  - {name: speed_2.0, family: actuator, split: extrapolation, grid: mixed, base: diff_new, robot: {actuator: {max_speed: 2.0}}}
  - {name: holo_speed_3.5, family: actuator, split: extrapolation, grid: paper, base: sensor4, robot: {actuator: {max_speed: 3.5}}}
  # --- actuators on the husky grid, whose differential robots pretrained with a weakened drive
  - {name: gain_0.7_on_husky_grid, family: actuator, split: extrapolation, grid: husky, base: diff_weak}
  - {name: gain_1.4_on_husky_grid, family: actuator, split: extrapolation, grid: husky, base: diff_weak, robot: {actuator: {gain: 1.4}}}
  - {name: speed_1.8_on_husky_grid, family: actuator, split: extrapolation, grid: husky, base: diff_slow}
  - {name: speed_2.0_on_husky_grid, family: actuator, split: extrapolation, grid: husky, base: diff_slow, robot: {actuator: {max_speed: 2.0}}}
  # --- drive
  - {name: diff_in_mixed, family: drive, split: interpolation, grid: mixed, base: diff_new}
  - {name: holo_in_mixed, family: drive, split: interpolation, grid: mixed, base: holo_new}
  - {name: diff_on_paper, family: drive, split: extrapolation, grid: paper, robot: {drive: differential, sensor: {bias: [0.75, 0.75], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_std: 0.05}, actuator: {max_speed: 2.5}}}
  # --- body
  - name: husky_0.5
    family: body
    split: extrapolation
    grid: mixed
    base: diff_new
    robot: &husky
      body: {urdf: husky/husky.urdf, left_wheels: [front_left_wheel, rear_left_wheel], right_wheels: [front_right_wheel, rear_right_wheel], casters: [], wheel_torque: 40.0, track: 1.75}
  - {name: husky_0.2_0.8, family: body, split: extrapolation, grid: mixed, base: diff_new, robot: {<<: *husky, sensor: {bias: [0.2, 0.8]}}}
  # the husky grid's Husky at sensors it did not pretrain with
  - {name: husky_0.5_in_husky_grid, family: body, split: interpolation, grid: husky, base: husky_new}
  - {name: husky_0.2_0.8_in_husky_grid, family: body, split: interpolation, grid: husky, base: husky_new, robot: {sensor: {bias: [0.2, 0.8]}}}
  # --- dynamics (the shipped differential body, scaled)
  - {name: mass_x3, family: dynamics, split: extrapolation, grid: mixed, base: diff_new, robot: {body: {urdf: differential.urdf, mass_scale: 3.0}}}
  - {name: mass_x0.5, family: dynamics, split: extrapolation, grid: mixed, base: diff_new, robot: {body: {urdf: differential.urdf, mass_scale: 0.5}}}
  - {name: friction_0.3, family: dynamics, split: extrapolation, grid: mixed, base: diff_new, robot: {body: {urdf: differential.urdf, ground_friction: 0.3}}}
  - {name: friction_0.1, family: dynamics, split: extrapolation, grid: mixed, base: diff_new, robot: {body: {urdf: differential.urdf, ground_friction: 0.1}}}
