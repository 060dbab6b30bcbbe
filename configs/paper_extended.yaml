# The paper's grid with transfer that extrapolates: a new robot is identified online
# from its sensor stream first; the in-range part of its bias goes to the new embedding p_rho,
# the out-of-range part into a 2-D reading offset (learn/calibration.py); both are trained on
# task 0 only if the paper's probe rule fails. Everything shared stays frozen.
# Besides the paper's sensor4, robots OUTSIDE the pretrained range [0, 1]^2:
name: paper_extended
seeds: [0]
observation_window: 5
reward_distance_scale: 0.2
tasks:
  - {name: "task 0", goal: [3.5, 3.5], success_radius: 0.5, episode_length: 40}
  - {name: "task 1", goal: [-3.5, 3.5], success_radius: 0.5, episode_length: 40}
  - {name: "task 2", goal: [-3.5, -3.5], success_radius: 0.5, episode_length: 40}
  - {name: "task 3", goal: [3.5, -3.5], success_radius: 0.5, episode_length: 40}
hardware:
  - {name: sensor0, drive: holonomic, sensor: {bias: [0.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: sensor1, drive: holonomic, sensor: {bias: [1.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: sensor2, drive: holonomic, sensor: {bias: [0.0, 1.0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: sensor3, drive: holonomic, sensor: {bias: [1.0, 1.0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: sensor4, drive: holonomic, sensor: {bias: [0.75, 0.75], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: far_low, drive: holonomic, sensor: {bias: [-1.0, -1.0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: far_high, drive: holonomic, sensor: {bias: [2.0, 2.0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: far_mixed, drive: holonomic, sensor: {bias: [2.0, -1.0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
pretrain:
  tasks: [0, 1, 2, 3]
  hardware: [sensor0, sensor1, sensor2, sensor3]
transfer:
  hardware: sensor4
  also_hardware: [far_low, far_high, far_mixed]
  task: 0
  zero_shot_tasks: [1, 2, 3]
  max_env_steps: 100000
  adapter: calibration
physics:
  control_dt: 0.1
transfer_map:
  low: -1.0
  high: 2.0
  step: 0.25
