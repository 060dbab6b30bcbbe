# configs/husky_grid.yaml with the shipped differential robot's drive given as hardware profiles
# instead of drawn at random: diff0-2 at gain 1.0 and diffw0-2 at gain 0.75, the same three
# biases, each episode weakened by only 0-10 % per axis (husky_grid: one gain, 0-35 %), so that
# diff_weak's 0.7 lies inside the weak profile's drives (0.675-0.75). The Husky robots and the
# new robots (husky_new, diff_weak at gain 0.7, diff_slow at 1.8 m/s) are husky_grid's; 36 cells,
# so 576 episodes per iteration (16 per cell); every cell trained to 0.95, as husky_grid is, but
# the claims judged at 0.95 too (husky_grid: 0.9); z_e has 4 dimensions (bias, body, drive). The descriptor runs beside online identification and acts
# with z_e at each robot's fitted drive (reference: latent).
# Measured (3 seeds, AMD EPYC): every seed solves (4.6M-5.3M env steps), 47 of 64 claims pass,
# every one but today's online identifier's; the descriptor passes the online acceptance on all
# three new robots over 3 seeds x 500 robots (first episode >= 0.957 pooled, worst seed-task cell
# 0.926, carried over >= 0.985). husky_grid trained to 0.9 failed diff_weak; trained to 0.95 it
# passes too (benchmarks/RESULTS.md, "Identification", its first two sections).
#   bullet-transfer run configs/husky_grid_gains.yaml --seeds 0-2 --out DIR
#   python benchmarks/descriptor_robots.py --run DIR
name: husky_grid_gains
seeds: [0, 1, 2]
observation_window: 5
tasks:
  - {name: "task 0", goal: [3.5, 3.5], success_radius: 0.5, episode_length: 40}
  - {name: "task 1", goal: [-3.5, 3.5], success_radius: 0.5, episode_length: 40}
  - {name: "task 2", goal: [-3.5, -3.5], success_radius: 0.5, episode_length: 40}
  - {name: "task 3", goal: [3.5, -3.5], success_radius: 0.5, episode_length: 40}
hardware:
  - {name: diff0, drive: differential, sensor: {bias: [0.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5, speed_jitter: 0.1, turn_jitter: 0.1}}
  - {name: diffw0, drive: differential, sensor: {bias: [0.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5, gain: 0.75, speed_jitter: 0.1, turn_jitter: 0.1}}
  - {name: diff1, drive: differential, sensor: {bias: [1.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5, speed_jitter: 0.1, turn_jitter: 0.1}}
  - {name: diffw1, drive: differential, sensor: {bias: [1.0, 0.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5, gain: 0.75, speed_jitter: 0.1, turn_jitter: 0.1}}
  - {name: diff2, drive: differential, sensor: {bias: [0.0, 1.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5, speed_jitter: 0.1, turn_jitter: 0.1}}
  - {name: diffw2, drive: differential, sensor: {bias: [0.0, 1.0], covariance: [[0.5, 0.0], [0.0, 0.5]], heading_bias: 0.0, heading_std: 0.05}, actuator: {max_speed: 2.5, gain: 0.75, speed_jitter: 0.1, turn_jitter: 0.1}}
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
  hardware: [diff0, diffw0, diff1, diffw1, diff2, diffw2, husky0, husky1, husky2]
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
  # Every cell at 0.95 (the schema's default target and margin: a cell passes at 0.97 on its
  # screen, or at 0.96 pooled over 500 episodes). Trained to 0.9 with margin 0.06, husky_grid's
  # policy with husky_new's true bias scored 0.954 on task 3 (seed 0): no z_e carried it over at 0.97.
  success_target: 0.95
  # husky_grid's learner, with one z_e dimension more for the drive (bias, body, drive: 4).
  z_hw_dim: 4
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
  # 16 episodes per cell and iteration, as the paper grid has (36 cells here).
  episodes_per_iter: 576
  # Screens every 10 iterations once training success is at 0.9; husky_grid's 12M budget (the
  # 3 seeds solved in 4.6M-5.3M env steps).
  eval_every: 10
  eval_min_train_success: 0.9
  eval_margin: 0.02
  max_env_steps: 12000000
identification:
  # The descriptor beside today's online identification, on every new robot of every seed (the
  # report's identification table and claims).
  methods: [online, descriptor]
  # Each differential robot's position readings are read against shadows of its body
  # (adapt/shadow_odometry.py), one per candidate drive gain, so that diff_weak's drive, off its
  # spec sheet, is fitted; the heading bias is read along the path. husky_grid's settings but the
  # drive fit's reference; benchmarks/RESULTS.md, "Identification", has the numbers.
  descriptor:
    heading: path
    odometry: shadow
    shadow_turn_std: 0.3
    drive:
      gains: [0.5, 0.6, 0.7, 0.85, 1.0, 1.2, 1.4, 1.7, 2.0]
      # z_e carries the fitted drive (the bias map's drive column: z_e = W bias + w level + b_body,
      # the level the log of the mean top speed, within the pretrained ones), and commands are
      # scaled only to the drive that z_e stands for. With the map's z_e between the two gains and
      # commands scaled to their mean drive (reference: episode_mean) seed 0's task 1 scored 0.42
      # (diff_weak) and 0.76 (diff_slow); at gain 0.65 that setting was the better one.
      reference: latent
      compensate_up: true
      # The carried-over episode starts from the first one's gain, not from the prior again.
      carry_over: true
