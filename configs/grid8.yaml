# 8 x 8 grid for the sweep benchmark: 8 goals on the paper's circle (radius 4.95 m) x 8
# sensor biases; the held-out sensor is the paper's (0.75, 0.75).
name: grid8
seeds: [0]
observation_window: 5
tasks:
  - {name: "goal 0", goal: [3.5, 3.5], success_radius: 0.5, episode_length: 40}
  - {name: "goal 1", goal: [0.0, 4.95], success_radius: 0.5, episode_length: 40}
  - {name: "goal 2", goal: [-3.5, 3.5], success_radius: 0.5, episode_length: 40}
  - {name: "goal 3", goal: [-4.95, 0.0], success_radius: 0.5, episode_length: 40}
  - {name: "goal 4", goal: [-3.5, -3.5], success_radius: 0.5, episode_length: 40}
  - {name: "goal 5", goal: [-0.0, -4.95], success_radius: 0.5, episode_length: 40}
  - {name: "goal 6", goal: [3.5, -3.5], success_radius: 0.5, episode_length: 40}
  - {name: "goal 7", goal: [4.95, -0.0], success_radius: 0.5, episode_length: 40}
hardware:
  - {name: sensor0, drive: holonomic, sensor: {bias: [0, 0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: sensor1, drive: holonomic, sensor: {bias: [1, 0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: sensor2, drive: holonomic, sensor: {bias: [0, 1], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: sensor3, drive: holonomic, sensor: {bias: [1, 1], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: sensor4, drive: holonomic, sensor: {bias: [0.5, 0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: sensor5, drive: holonomic, sensor: {bias: [0, 0.5], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: sensor6, drive: holonomic, sensor: {bias: [1, 0.5], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: sensor7, drive: holonomic, sensor: {bias: [0.5, 1], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: sensor_new, drive: holonomic, sensor: {bias: [0.75, 0.75], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
pretrain:
  tasks: [0, 1, 2, 3, 4, 5, 6, 7]
  hardware: [sensor0, sensor1, sensor2, sensor3, sensor4, sensor5, sensor6, sensor7]
transfer:
  hardware: sensor_new
  task: 0
  zero_shot_tasks: [1, 2, 3, 4, 5, 6, 7]
learner:
  # 8 episodes per cell and iteration, as 16 are for the 4 x 4 grid at 256.
  episodes_per_iter: 512
  max_env_steps: 12000000
