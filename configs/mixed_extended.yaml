# The mixed-drive grid (configs/mixed.yaml) with transfer that extrapolates
# (transfer.adapter: calibration): differential robots OUTSIDE the triangle of the three
# pretrained differential sensors and with heading biases the pretraining never had. Each is
# identified online first (bias, noise covariance, heading bias from the standing first
# reading); only p_rho and the robot's reading calibration are trained, on task 0.
#   bullet-transfer run configs/mixed_extended.yaml --seeds 0-2 --out reports/mixed_extended
name: mixed_extended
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
  - {name: diff_new, drive: differential, sensor: {bias: [0.5, 0.5], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5}}
  - {name: holo_new, drive: holonomic, sensor: {bias: [0.5, 0.5], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: diff_out_a, drive: differential, sensor: {bias: [0.8, 0.8], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5}}
  - {name: diff_out_b, drive: differential, sensor: {bias: [-0.4, 0.3], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5}}
  - {name: diff_heading, drive: differential, sensor: {bias: [0.5, 0.5], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.15, heading_std: 0.05}, actuator: {max_speed: 2.5}}
  - {name: diff_out_heading, drive: differential, sensor: {bias: [0.8, 0.8], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.1, heading_std: 0.05}, actuator: {max_speed: 2.5}}
pretrain:
  tasks: [0, 1, 2, 3]
  hardware: [holo0, holo1, holo2, diff0, diff1, diff2]
transfer:
  hardware: diff_new
  also_hardware: [holo_new, diff_out_a, diff_out_b, diff_heading, diff_out_heading]
  adapter: calibration
  max_env_steps: 100000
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
  # 16 episodes per cell and iteration, as the paper grid has (24 cells here).
  episodes_per_iter: 384
  # An evaluation of all 24 cells costs 96k env steps (6 iterations): screen only when training
  # success is near the target, and every 10 iterations. Margin 0.06: pass at 0.96 on the
  # screen or 0.93 pooled over 500 episodes. At 0.04 (0.92 pooled) seed 0 stopped 0.6M steps
  # earlier and its embedding carried holo_new to only 0.70 on task 2 (0.935 after the
  # longer training, with transfer.min_iterations 3).
  eval_every: 10
  eval_min_train_success: 0.85
  eval_margin: 0.06
  max_env_steps: 6000000
identification:
  # The descriptor's settings for these robots; they take effect (and enter the hash) only where
  # the descriptor runs: --set 'identification.methods=[online, descriptor]'. 3 seeds x 500
  # robots, first episode, worst seed-task cell (benchmarks/RESULTS.md, "Identification"):
  # with the settings of configs/mixed4_extended.yaml alone, diff_new 0.742, diff_heading 0.742,
  # diff_out_heading 0.648, diff_out_a 0.664 (all seed 1, task 0); with the profile anchor as well,
  # 0.972, 0.970, 0.988, 0.988, and every new robot is at 0.95 or more pooled on every task.
  descriptor:
    # The heading bias read along the path against a shadow of the body, applied where 2
    # standard errors from 0 (configs/mixed4_extended.yaml has the measurements).
    heading: path
    heading_z: 2.0
    # Position readings read against shadows of the body, with the turn-rate correction.
    odometry: shadow
    shadow_turn_std: 0.3
    # Act with a pretrained profile's own z_e and take the rest of the bias estimate off the
    # readings. This grid's three differential sensors are a triangle; the policy of seed 1 fails
    # at the map's z_e inside it (diff1 itself, identified with the map: 0.58 on task 0; at its
    # own z_e 0.995). A margin beyond the grid's size keeps the profile chosen at the first
    # reading all episode: re-anchored as the estimate moves, the robot's view jumps by a metre
    # between profiles (diff_new, as near to all three: 0.815 at margin 0.1, 1.000 held;
    # seed 1, 200 robots).
    anchor: profile
    anchor_margin: 10.0
    # The drive fit beside the shadow odometry: without it the shadows drive at the spec sheet,
    # and a robot whose drive is off it is read against a wrong path (bench standard's gain 0.7
    # and 1.4: 0.028 and 0.003; with the fit 0.615 and 0.870). Stronger drives get scaled-down
    # commands, weaker ones scaled-up, and the carried-over episode starts from the first one's
    # fit. It costs this config's own robots, whose drive is the grid's, 2-4 points on task 1
    # (0.951-0.971 pooled, 3 seeds x 500 robots; every seed-task cell 0.928 or more).
    drive:
      gains: [0.5, 0.6, 0.7, 0.85, 1.0, 1.2, 1.4, 1.7, 2.0]
      compensate_up: true
      carry_over: true
