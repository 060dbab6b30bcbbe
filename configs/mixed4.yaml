# The mixed-drive grid (configs/mixed.yaml) with a fourth differential sensor, bias (1, 1).
# In mixed.yaml the held-out diff_new, bias (0.5, 0.5), lies on the edge between the pretrained
# differential sensors (1, 0) and (0, 1): their triangle has it on its boundary, and on seed 1 its
# first-episode online identification was 0.640 on task 0 and its p_rho transfer 0.716 zero-shot
# on task 3, with every pretraining cell solved. Here the four differential sensors form a square
# around it, as the paper's four sensor biases do around its new one (benchmarks/RESULTS.md,
# "Mixed drives"). The holonomic half and every learner setting are mixed.yaml's; 28 cells at 16
# episodes each per iteration.
#   bullet-transfer run configs/mixed4.yaml --seeds 0-2 --out reports/mixed4
#
# From mixed.yaml:
# Cross-drive grid: the paper's 4 tasks x {holonomic, differential} x 3 sensor biases.
# Differential robots observe their heading with a bias and noise. Held out: a differential
# robot with an unseen bias (the default transfer target) and a holonomic one (holo_new).
# Differential robots are capped at 2.5 m/s: their wheels are friction limited (~6.7 m/s^2),
# and at 5 m/s full-speed reversals made the motion much harder to learn.
name: mixed4
seeds: [0, 1, 2]
observation_window: 5
tasks:
  - {name: "task 0", goal: [3.5, 3.5], success_radius: 0.5, episode_length: 40}
  - {name: "task 1", goal: [-3.5, 3.5], success_radius: 0.5, episode_length: 40}
  - {name: "task 2", goal: [-3.5, -3.5], success_radius: 0.5, episode_length: 40}
  - {name: "task 3", goal: [3.5, -3.5], success_radius: 0.5, episode_length: 40}
hardware:
  - {name: holo0, drive: holonomic, sensor: {bias: [0.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: holo1, drive: holonomic, sensor: {bias: [1.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: holo2, drive: holonomic, sensor: {bias: [0.0, 1.0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: diff0, drive: differential, sensor: {bias: [0.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5}}
  - {name: diff1, drive: differential, sensor: {bias: [1.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5}}
  - {name: diff2, drive: differential, sensor: {bias: [0.0, 1.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5}}
  - {name: diff3, drive: differential, sensor: {bias: [1.0, 1.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5}}
  - {name: diff_new, drive: differential, sensor: {bias: [0.5, 0.5], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5}}
  - {name: holo_new, drive: holonomic, sensor: {bias: [0.5, 0.5], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
pretrain:
  tasks: [0, 1, 2, 3]
  hardware: [holo0, holo1, holo2, diff0, diff1, diff2, diff3]
transfer:
  hardware: diff_new
  also_hardware: [holo_new]
  task: 0
  zero_shot_tasks: [1, 2, 3]
  # The same-drive centroid p_rho starts from often solves task 0 already; train it anyway
  # (3 iterations = 38,400 env steps) so that it fits the new robot, not just task 0.
  min_iterations: 3
learner:
  success_target: 0.9
  # Tuned here, one pretraining each on the hardest seeds (benchmarks/RESULTS.md, mixed drives).
  # The hardware latent carries the drive type as well as the bias: 3 dimensions, not 2.
  z_hw_dim: 3
  hidden: [128, 128]
  lr: 0.003
  # Linear decay to 0.1 x lr over the budget: at a constant 3e-3 the worst differential cell
  # kept oscillating between 0.1 and 0.8 for millions of steps.
  lr_final_fraction: 0.1
  # Every cell pulls on the policy equally; the differential cells with goals behind the robot
  # (tasks 1, 2) otherwise stayed at 0 success for millions of steps on some seeds.
  advantage_norm: cell
  # 10x the paper's entropy bonus: the action std fell from 0.3 to 0.09 within 1.4M steps, and
  # with it the exploration those cells need to find the turn.
  alpha3: 0.01
  # 16 episodes per cell and iteration, as the paper grid has (28 cells here).
  episodes_per_iter: 448
  # An evaluation of all 28 cells costs 112k env steps (6 iterations): screen only when training
  # success is near the target, and every 10 iterations. Margin 0.06: pass at 0.96 on the
  # screen or 0.93 pooled over 500 episodes. At 0.04 (0.92 pooled) seed 0 stopped 0.6M steps
  # earlier and its embedding carried holo_new to only 0.70 on task 2 (0.935 after the
  # longer training, with transfer.min_iterations 3).
  eval_every: 10
  eval_min_train_success: 0.85
  eval_margin: 0.06
  max_env_steps: 6000000
