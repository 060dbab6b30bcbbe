# configs/mixed_extended.yaml with the differential robots' drive drawn anew each episode in
# pretraining, so that the policy carries drives off the spec sheet. On mixed_extended's grid,
# whose drives are fixed, a diff_new with a weaker drive (gain 0.7) or a lower top speed fails
# even with its commands scaled exactly to the grid's drive (benchmarks/policy_cap.py, seed 1,
# diff0's z_e: 0.28 / 0.83 / 0.69 / 0.12): the policy's saturated commands are beyond the
# weaker drive. Here diff0-2 drive at 1.4 x their spec sheet, weakened each episode by a random
# 0-50 % in speed and, independently, in turn rate: 0.7-1.4 x the spec sheet (mean 1.05), the
# bench's actuator scenarios included. The three new robots below are those scenarios:
#   diff_weak    diff_new with a weaker drive (gain 0.7)        (bench standard's gain_0.7)
#   diff_strong  diff_new with a stronger drive (gain 1.4)      (gain_1.4)
#   diff_slow    diff_new with a top speed of 2.0 m/s, not 2.5  (speed_2.0)
# Measured (benchmarks/RESULTS.md, "Identification"): seed 1 does not solve within the 6M env
# steps (its worst training cell 0.84); with the drive scaled exactly, every seed's policy
# reaches 0.935 or more on every task with gain 0.7 and 1.4. The descriptor's first episode on the
# three new robots: 0.908-0.988 per task pooled (on mixed_extended's grid 0.565-0.963), at 2-4
# points below mixed_extended on diff_new's tasks 1-2 (3 seeds x 200 robots).
#   bullet-transfer run configs/mixed_drive_range.yaml --seeds 0-2 --out reports/mixed_drive_range
name: mixed_drive_range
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
  - {name: diff0, drive: differential, sensor: {bias: [0.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5, gain: 1.4, speed_jitter: 0.5, turn_jitter: 0.5}}
  - {name: diff1, drive: differential, sensor: {bias: [1.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5, gain: 1.4, speed_jitter: 0.5, turn_jitter: 0.5}}
  - {name: diff2, drive: differential, sensor: {bias: [0.0, 1.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5, gain: 1.4, speed_jitter: 0.5, turn_jitter: 0.5}}
  - {name: diff_new, drive: differential, sensor: {bias: [0.5, 0.5], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5}}
  - {name: holo_new, drive: holonomic, sensor: {bias: [0.5, 0.5], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: diff_out_a, drive: differential, sensor: {bias: [0.8, 0.8], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5}}
  - {name: diff_out_b, drive: differential, sensor: {bias: [-0.4, 0.3], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5}}
  - {name: diff_heading, drive: differential, sensor: {bias: [0.5, 0.5], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.15, heading_std: 0.05}, actuator: {max_speed: 2.5}}
  - {name: diff_out_heading, drive: differential, sensor: {bias: [0.8, 0.8], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.1, heading_std: 0.05}, actuator: {max_speed: 2.5}}
  - {name: diff_weak, drive: differential, sensor: {bias: [0.5, 0.5], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5, gain: 0.7}}
  - {name: diff_strong, drive: differential, sensor: {bias: [0.5, 0.5], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5, gain: 1.4}}
  - {name: diff_slow, drive: differential, sensor: {bias: [0.5, 0.5], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.0}}
pretrain:
  tasks: [0, 1, 2, 3]
  hardware: [holo0, holo1, holo2, diff0, diff1, diff2]
transfer:
  hardware: diff_new
  also_hardware: [holo_new, diff_out_a, diff_out_b, diff_heading, diff_out_heading, diff_weak, diff_strong, diff_slow]
  adapter: calibration
  max_env_steps: 100000
  task: 0
  zero_shot_tasks: [1, 2, 3]
  # The same-drive centroid p_rho starts from often solves task 0 already; train it anyway
  # (3 iterations = 38,400 env steps) so that it fits the new robot, not just task 0.
  min_iterations: 3
learner:
  # configs/mixed_extended.yaml's learner, value for value (its comments say why each is set).
  success_target: 0.9
  z_hw_dim: 3
  hidden: [128, 128]
  lr: 0.003
  lr_final_fraction: 0.1
  advantage_norm: cell
  alpha3: 0.01
  episodes_per_iter: 384
  eval_every: 10
  eval_min_train_success: 0.85
  eval_margin: 0.06
  max_env_steps: 6000000
identification:
  # configs/mixed_extended.yaml's descriptor settings (its comments have their measurements), with
  # commands scaled to the pretraining's mean drive, 1.05 x the spec sheet (reference: episode_mean).
  # They take effect only where the descriptor runs: --set 'identification.methods=[online, descriptor]'.
  descriptor:
    heading: path
    heading_z: 2.0
    odometry: shadow
    shadow_turn_std: 0.3
    anchor: profile
    anchor_margin: 10.0
    drive:
      gains: [0.5, 0.6, 0.7, 0.85, 1.0, 1.2, 1.4, 1.7, 2.0]
      reference: episode_mean
      compensate_up: true
      carry_over: true
