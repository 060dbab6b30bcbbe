# New hardware out of the mixed-drive grid: the pretraining grid of
# configs/mixed_extended.yaml (4 goals x 3 holonomic + 3 differential sensors, same learner),
# and three held-out robots whose sensor is diff0's, so only the hardware is new:
#   husky      pybullet_data's four-wheel skid-steer Husky (~50 kg; README "Your own robot")
#   diff_weak  the shipped differential robot with a weaker drive (actuator gain 0.7)
#   diff_slow  the shipped differential robot with a slower drive (max speed 1.8 m/s)
# Each gets the paper's transfer (a new hardware embedding p_rho trained on task 0), then runs
# tasks 1-3 zero-shot.
#   bullet-transfer run configs/husky.yaml --seeds 0-2 --out reports/husky
name: husky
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
  - name: husky
    drive: differential
    sensor: {bias: [0.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}
    actuator: {max_speed: 2.5}
    body:
      urdf: husky/husky.urdf
      left_wheels: [front_left_wheel, rear_left_wheel]
      right_wheels: [front_right_wheel, rear_right_wheel]
      casters: []
      wheel_torque: 40.0    # N m; the URDF gives its wheels no effort limit
      track: 1.75           # effective skid-steer track, measured (geometric: 0.571 m)
  - {name: diff_weak, drive: differential, sensor: {bias: [0.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5, gain: 0.7}}
  - {name: diff_slow, drive: differential, sensor: {bias: [0.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 1.8}}
pretrain:
  tasks: [0, 1, 2, 3]
  hardware: [holo0, holo1, holo2, diff0, diff1, diff2]
transfer:
  hardware: husky
  also_hardware: [diff_weak, diff_slow]
  max_env_steps: 100000
  task: 0
  zero_shot_tasks: [1, 2, 3]
  # The same-drive centroid p_rho starts from may solve task 0 already; train it anyway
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
