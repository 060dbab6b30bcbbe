# Tiny config for tests: 2 tasks x 2 sensors, short episodes, small batches.
name: smoke
seeds: [0]
observation_window: 3
tasks:
  - {name: "east", goal: [1.5, 0.0], success_radius: 0.75, episode_length: 12}
  - {name: "north", goal: [0.0, 1.5], success_radius: 0.75, episode_length: 12}
hardware:
  - {name: clean, drive: holonomic, sensor: {bias: [0.0, 0.0], covariance: [[0.05, 0.0], [0.0, 0.05]]}}
  - {name: shifted, drive: holonomic, sensor: {bias: [0.6, 0.0], covariance: [[0.05, 0.0], [0.0, 0.05]]}}
  - {name: new, drive: holonomic, sensor: {bias: [0.45, 0.0], covariance: [[0.05, 0.0], [0.0, 0.05]]}}
pretrain:
  tasks: [0, 1]
  hardware: [clean, shifted]
transfer:
  hardware: new
  task: 0
  zero_shot_tasks: [1]
  max_env_steps: 20000
  episodes_per_iter: 64
learner:
  hidden: [32, 32]
  inference_window: 3
  episodes_per_iter: 64
  minibatch: 256
  epochs: 2
  max_env_steps: 30000
  success_target: 0.9
  eval_every: 2
  eval_episodes: 16
  eval_min_train_success: 0.0
evaluation:
  episodes_per_cell: 32
  bootstrap_reps: 200
  saved_trajectories: 2
identification:
  online_episodes: 32
  shortcut_episodes: 8
estimator:
  rounds: 2
  episodes_per_round: 64
  epochs: 5
