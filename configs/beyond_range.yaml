# The paper's grid with transfer that extrapolates: a new robot is identified online
# from its sensor stream first; the in-range part of its bias goes to the new embedding p_rho,
# the out-of-range part into a 2-D reading offset (learn/calibration.py); both are trained on
# task 0 only if the paper's probe rule fails. Everything shared stays frozen.
# The acceptance run: 9 points spread over [-1, 2]^2 (corners, edge midpoints,
# centre) and two noisier sensors inside the range, 3 seeds, 500 episodes per cell:
#   bullet-transfer run configs/beyond_range.yaml --seeds 0-2 --out reports/beyond_range
# Online identification is scored on 200 fresh robots per task here (paper.yaml: 500).
name: beyond_range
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
  - {name: corner_ll, drive: holonomic, sensor: {bias: [-1.0, -1.0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: corner_lr, drive: holonomic, sensor: {bias: [2.0, -1.0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: corner_ul, drive: holonomic, sensor: {bias: [-1.0, 2.0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: corner_ur, drive: holonomic, sensor: {bias: [2.0, 2.0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: edge_b, drive: holonomic, sensor: {bias: [0.5, -1.0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: edge_l, drive: holonomic, sensor: {bias: [-1.0, 0.5], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: edge_r, drive: holonomic, sensor: {bias: [2.0, 0.5], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: edge_t, drive: holonomic, sensor: {bias: [0.5, 2.0], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: centre, drive: holonomic, sensor: {bias: [0.5, 0.5], covariance: [[0.5, 0.0], [0.0, 0.5]]}}
  - {name: noisy, drive: holonomic, sensor: {bias: [0.75, 0.75], covariance: [[1.0, 0.0], [0.0, 1.0]]}}
  - {name: correlated, drive: holonomic, sensor: {bias: [0.75, 0.75], covariance: [[0.5, 0.3], [0.3, 0.5]]}}
pretrain:
  tasks: [0, 1, 2, 3]
  hardware: [sensor0, sensor1, sensor2, sensor3]
transfer:
  hardware: sensor4
  also_hardware: [corner_ll, corner_lr, corner_ul, corner_ur, edge_b, edge_l, edge_r, edge_t, centre, noisy, correlated]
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
identification:
  # Both identifiers side by side on every new robot. 3 seeds x 500 robots: the descriptor (it
  # matches each robot's noise) solves every new robot in the first episode (>= 0.95 per task
  # pooled, >= 0.9 per seed and task, >= 0.97 with the estimate carried over); online misses on
  # the noisier sensor (0.917-0.934) and on the correlated sensor's carried-over episode (0.963),
  # and is within 0.006 of the descriptor elsewhere (benchmarks/RESULTS.md, "Identification").
  methods: [online, descriptor]
  online_episodes: 200
