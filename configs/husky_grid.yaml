# What carries new drives. configs/husky.yaml showed that a grid which never varied
# the drive does not: after the paper's transfer on task 0, Husky 0.00 zero-shot on tasks 2-3 and
# diff_weak 0.06 on task 2 (benchmarks/RESULTS.md, "Husky and actuator variants"). Here the pretraining varies the
# drive as well as the sensor, all differential robots:
#   diff0-2      the shipped differential robot, biases (0, 0), (1, 0), (0, 1), each episode with a
#                drive weakened by a random 0-35 % in speed and, independently, in turn rate
#                (actuator speed_jitter / turn_jitter: a battery or payload that changes)
#   husky0-2     pybullet_data's Husky (a 50 kg four-wheel skid steer), the same three biases
# The new robots, each transferred on task 0 and run zero-shot on tasks 1-3:
#   husky_new    Husky with a sensor no robot pretrained with, bias (0.5, 0.5)
#   diff_weak    the shipped robot with a weaker drive (gain 0.7) and bias (0, 0)
#   diff_slow    the shipped robot with a slower drive (max speed 1.8 m/s) and bias (0, 0)
# The transfer is the calibration adapter (learn/calibration.py): the bias is identified online
# and mapped to z_e = W bias + b_body, one intercept per body (learn/estimator.BiasToLatent), then
# probed. With Husky at only (0, 0) and (1, 0) and husky_new at (0, 1), 3 seeds reached Husky
# task 3 0.821 only (docs/history.md, "what carries new drives").
# Every cell is trained to 0.95, the claims are judged at 0.9 (learner, evaluation below), and the
# descriptor runs beside online identification. Measured (3 seeds, AMD EPYC, 55 min): 63 of 66
# claims pass; the descriptor passes the first-episode acceptance on all three new robots
# (benchmarks/RESULTS.md, "Identification").
#   bullet-transfer run configs/husky_grid.yaml --seeds 0-2 --out reports/husky_grid
name: husky_grid
seeds: [0, 1, 2]
observation_window: 5
tasks:
  - {name: "task 0", goal: [3.5, 3.5], success_radius: 0.5, episode_length: 40}
  - {name: "task 1", goal: [-3.5, 3.5], success_radius: 0.5, episode_length: 40}
  - {name: "task 2", goal: [-3.5, -3.5], success_radius: 0.5, episode_length: 40}
  - {name: "task 3", goal: [3.5, -3.5], success_radius: 0.5, episode_length: 40}
hardware:
  - {name: diff0, drive: differential, sensor: {bias: [0.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5, speed_jitter: 0.35, turn_jitter: 0.35}}
  - {name: diff1, drive: differential, sensor: {bias: [1.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5, speed_jitter: 0.35, turn_jitter: 0.35}}
  - {name: diff2, drive: differential, sensor: {bias: [0.0, 1.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5, speed_jitter: 0.35, turn_jitter: 0.35}}
  - name: husky0
    drive: differential
    sensor: {bias: [0.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}
    actuator: {max_speed: 2.5}
    body: &husky_body
      urdf: husky/husky.urdf
      left_wheels: [front_left_wheel, rear_left_wheel]
      right_wheels: [front_right_wheel, rear_right_wheel]
      casters: []
      wheel_torque: 40.0    # N m; the URDF gives its wheels no effort limit
      track: 1.75           # effective skid-steer track, measured (geometric: 0.571 m)
  - name: husky1
    drive: differential
    sensor: {bias: [1.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}
    actuator: {max_speed: 2.5}
    body: *husky_body
  - name: husky2
    drive: differential
    sensor: {bias: [0.0, 1.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}
    actuator: {max_speed: 2.5}
    body: *husky_body
  - name: husky_new
    drive: differential
    sensor: {bias: [0.5, 0.5], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}
    actuator: {max_speed: 2.5}
    body: *husky_body
  - {name: diff_weak, drive: differential, sensor: {bias: [0.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5, gain: 0.7}}
  - {name: diff_slow, drive: differential, sensor: {bias: [0.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 1.8}}
pretrain:
  tasks: [0, 1, 2, 3]
  hardware: [diff0, diff1, diff2, husky0, husky1, husky2]
transfer:
  hardware: husky_new
  also_hardware: [diff_weak, diff_slow]
  max_env_steps: 100000
  task: 0
  zero_shot_tasks: [1, 2, 3]
  adapter: calibration
  # The probe rule alone: on seed 0 three probes with policy-gradient steps between them moved
  # z_e off the identified point and cost Husky 0.975 -> 0.725 on task 1 (200 episodes).
  min_iterations: 1
learner:
  # Trained to every cell at 0.95 (the schema's target and margin: a cell passes at 0.97 on its
  # screen, or at 0.96 pooled over 500 episodes); the claims keep the bar 0.9 (evaluation below).
  # At 0.9 and margin 0.06 the policy acting with husky_new's true bias scored 0.954 on task 3
  # (seed 0): no identifier could carry that task over at 0.97. At 0.95 the descriptor carries
  # every new robot over at 0.977-0.991 (3 seeds; benchmarks/RESULTS.md, "Identification").
  success_target: 0.95
  # configs/mixed_extended.yaml's learner (tuned there, benchmarks/RESULTS.md, mixed drives).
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
  # An evaluation of all 24 cells costs 96k env steps (6 iterations): screen only once training
  # success is at 0.9, and every 10 iterations. The 3 seeds solved in 3.2-3.8M env steps; the
  # budget leaves room for a slower seed.
  eval_every: 10
  eval_min_train_success: 0.9
  eval_margin: 0.02
  max_env_steps: 12000000
evaluation:
  # The claims' bar, below the stopping target: the calibration transfer's husky_new task 3
  # zero-shot is 0.940 on a grid trained to 0.95 (it was 0.9 on a grid trained to 0.9).
  claim_target: 0.9
identification:
  # The descriptor beside today's online identification, on every new robot of every seed (the
  # report's identification table and claims).
  methods: [online, descriptor]
  # The descriptor's settings for these robots. Each differential robot's position readings are
  # read against shadows of its body (adapt/shadow_odometry.py), one per candidate drive gain, so
  # that diff_weak's drive, off its spec sheet, is fitted; the heading bias is read along the path. benchmarks/RESULTS.md, "Identification", has the numbers.
  # On a drive that varies per episode (diff0-2's jitter) the shadows' single gain does not fit it:
  # the no-shortcut R^2 of the bias there is 0.32-0.36 (command odometry 0.78). The turn correction
  # (shadow_turn_std) takes it to 0.41-0.44 at no cost to the new robots; the speed ratio
  # (shadow_speed_std: 0.15, shadow_speed_same_prior: 0.8) to 0.82-0.83, at 0.2-4 points of their
  # first episode, so it is left off here.
  descriptor:
    heading: path
    odometry: shadow
    shadow_turn_std: 0.3
    drive:
      gains: [0.5, 0.6, 0.7, 0.85, 1.0, 1.2, 1.4, 1.7, 2.0]
      # Commands scaled to the drive the policy was trained on: diff0-2's spec sheet times 0.825,
      # the mean of their per-episode draws, up as well as down (clipped at the policy's limit).
      # At the spec sheet's own turn rate diff_slow stops short of task 2's goal: 0.744 on seed 2
      # without, 0.954 with (3 seeds x 500 robots: benchmarks/RESULTS.md, "Identification").
      reference: episode_mean
      compensate_up: true
      # The carried-over episode starts from the first one's gain, not from the prior again.
      carry_over: true
      # The path heading read over every reading so far against the gain the fit leads with now,
      # not summed against whichever gain led at each step: a gain-0.7 robot's first steps lead
      # with the prior's 1.0. diff_weak_heading's task 1 (husky_grid_heading.yaml) 0.929 -> 0.966
      # pooled, the other robots within 0.006 (benchmarks/RESULTS.md, "Identification").
      heading_refit: true
