# The paper's experiment (Tables II and III): 4 goal tasks x 4 sensor settings for
# pretraining; sensor 4 (bias (0.75, 0.75)) is used only for additional training, on task 0
# only; tasks 1-3 under sensor 4 are then run zero-shot. Every sensor has noise N(mu, 0.5 I).
name: paper
# One seed by default (the 5-minute run); the 5-seed acceptance run: --seeds 0-4.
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
pretrain:
  tasks: [0, 1, 2, 3]
  hardware: [sensor0, sensor1, sensor2, sensor3]
transfer:
  hardware: sensor4
  task: 0
  zero_shot_tasks: [1, 2, 3]
  max_env_steps: 50000
physics:
  # One control step = 0.1 s; |action| = 1 moves 0.5 m per step (the paper's move clip).
  control_dt: 0.1
learner:
  # 3e-3 rather than the schema's 2e-3: seeds 0-4 reach the stopping point in 0.79 x the env
  # steps (5.02M against 6.35M in all; 4e-3 was no better on seeds 0-2). benchmarks/RESULTS.md,
  # "Pretraining throughput".
  lr: 0.003
