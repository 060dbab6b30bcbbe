"""The experiment schema: frozen dataclasses, one docstring per field.

This is the file to read to know what a config can say. Every field declares its allowed
values through ``field(metadata=...)``: ``range=(lo, hi)`` (inclusive, ``None`` unbounded) or
``choices=(...)``; :mod:`bullet_transfer.config.load` checks them generically, so adding a
field needs no loader code. Every value that changes a result lives here (and so in the
config hash); code modules hold no tuning constants of their own.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any

from .body import BodyConfig
from .hashing import body_files, plugin_versions
from .identification import EstimatorConfig, IdentificationConfig, _rng, prune_unused_identification
from .transfer_map import TransferMapConfig

DRIVES = ("holonomic", "differential")
VARIANTS = ("separate", "combined", "no_hardware", "oracle")
MAX_SEED = 2**32 - 1


@dataclass(frozen=True)
class PhysicsConfig:
    """PyBullet stepping. One control step lasts ``control_dt`` for every drive, so max_speed
    means the same for both; each drive has its own substeps (the differential robot's
    contacts need a finer timestep than the contact-free holonomic joints; the measurements
    behind the defaults are in sim/world.py and benchmarks/RESULTS.md)."""

    control_dt: float = field(default=0.1, metadata=_rng(1e-3, 1.0))
    """Seconds per control step (one action)."""
    holonomic_substeps: int = field(default=1, metadata=_rng(1, 100))
    """stepSimulation calls per control step for holonomic robots (exact in one step)."""
    differential_substeps: int = field(default=2, metadata=_rng(1, 100))
    """stepSimulation calls per control step for differential robots (wheel contacts)."""
    solver_iterations: int = field(default=10, metadata=_rng(1, 200))
    """PyBullet constraint-solver iterations."""
    bodies_per_client: int = field(default=64, metadata=_rng(1, 1024))
    """Robots per PyBullet client (~35 MB each whatever its size; 64 within 15% of the fastest)."""

    def substeps(self, drive: str) -> int:
        return self.holonomic_substeps if drive == "holonomic" else self.differential_substeps

    def timestep(self, drive: str) -> float:
        return self.control_dt / self.substeps(drive)


@dataclass(frozen=True)
class SensorConfig:
    """The position/heading sensor of one robot (see envs/sensors.py for the reading order)."""

    bias: tuple[float, float] = field(default=(0.0, 0.0), metadata=_rng(-100.0, 100.0))
    """Constant offset mu_e added to the true position."""
    covariance: tuple[tuple[float, float], tuple[float, float]] = field(
        default=((0.5, 0.0), (0.0, 0.5)), metadata=_rng(-100.0, 100.0))
    """Covariance of the Gaussian position noise of each reading (symmetric PSD)."""
    heading_bias: float = field(default=0.0, metadata=_rng(-math.pi, math.pi))
    """Constant heading offset in rad (differential robots only)."""
    heading_std: float = field(default=0.0, metadata=_rng(0.0, math.pi))
    """Std of the heading noise in rad (differential robots only)."""
    scale_error: float = field(default=0.0, metadata=_rng(-0.5, 0.5))
    """Fault: readings scaled by (1 + scale_error)."""
    drift_std: float = field(default=0.0, metadata=_rng(0.0, 1.0))
    """Fault: std of a random-walk drift added per step."""
    dropout: float = field(default=0.0, metadata=_rng(0.0, 0.95))
    """Fault: probability that a reading repeats the previous one."""
    latency: int = field(default=0, metadata=_rng(0, 20))
    """Fault: readings arrive this many control steps late."""


@dataclass(frozen=True)
class ActuatorConfig:
    """How an action in [-1, 1]^2 becomes a velocity command."""

    max_speed: float = field(default=5.0, metadata=_rng(0.01, 20.0))
    """m/s at |action| = 1."""
    max_turn_rate: float = field(default=4.0, metadata=_rng(0.01, 20.0))
    """rad/s at |action| = 1 (differential robots)."""
    gain: float = field(default=1.0, metadata=_rng(0.05, 5.0))
    """Multiplies both speeds (a weaker or stronger drive)."""
    speed_jitter: float = field(default=0.0, metadata=_rng(0.0, 0.95))
    """Each episode the speed is weaker by a random fraction, uniform in [0, this]: a battery,
    payload or wear that changes between runs. 0: the same drive every episode (no draw)."""
    turn_jitter: float = field(default=0.0, metadata=_rng(0.0, 0.95))
    """As ``speed_jitter``, for the turn rate of a differential robot, drawn independently."""


@dataclass(frozen=True)
class HardwareProfile:
    """One robot: a drive type with its sensor and actuators."""

    name: str
    """Unique name; also a folder name (transfer/<name>/)."""
    drive: str = field(default="holonomic", metadata={"choices": DRIVES})
    """Drive kind: holonomic base or differential-drive robot (its body: ``body``)."""
    sensor: SensorConfig = SensorConfig()
    """Sensor model."""
    actuator: ActuatorConfig = ActuatorConfig()
    """Actuator model."""
    body: BodyConfig | None = None
    """The robot's URDF body (config/body.py); null: the drive's shipped body."""


@dataclass(frozen=True)
class TaskConfig:
    """A goal-reaching task from the origin."""

    name: str
    """Label in the report."""
    goal: tuple[float, float] = field(metadata=_rng(-50.0, 50.0))
    """Goal position in m."""
    success_radius: float = field(default=0.5, metadata=_rng(0.01, 10.0))
    """Success: TRUE final distance to the goal below this."""
    episode_length: int = field(default=40, metadata=_rng(1, 10000))
    """Control steps per episode (shared by all tasks: rollouts are episode-synchronous)."""


@dataclass(frozen=True)
class GridConfig:
    """Which tasks (by index) and hardware profiles (by name) form the pretraining grid."""

    tasks: tuple[int, ...]
    """Task indices into ``tasks``."""
    hardware: tuple[str, ...]
    """Profile names from ``hardware``."""


@dataclass(frozen=True)
class TransferConfig:
    """A new robot: a NEW hardware embedding p_rho trained on one task, everything else frozen."""

    hardware: str
    """The new profile (not in the pretraining grid)."""
    task: int = field(default=0, metadata=_rng(0, None))
    """The one task p_rho is trained on."""
    zero_shot_tasks: tuple[int, ...] = ()
    """Tasks then run zero-shot under the new profile (claims)."""
    also_hardware: tuple[str, ...] = ()
    """More new profiles, each transferred and evaluated like ``hardware``."""
    max_env_steps: int = field(default=50_000, metadata=_rng(1, None))
    """Budget on the new robot, probe episodes included."""
    episodes_per_iter: int = field(default=256, metadata=_rng(1, 100_000))
    """Episodes per iteration that sample z_e ~ p_rho for the policy gradient."""
    probe_episodes: int = field(default=64, metadata=_rng(1, 100_000))
    """Episodes per iteration acting with p_rho's mean; their success is the stopping test."""
    embedding_lr: float = field(default=0.05, metadata=_rng(1e-6, 10.0))
    """Adam learning rate of p_rho."""
    embedding_epochs: int = field(default=4, metadata=_rng(1, 100))
    """Gradient steps on p_rho per iteration."""
    init_std_floor: float = field(default=0.05, metadata=_rng(1e-4, 10.0))
    """p_rho starts with the spread of the pretrained latents as its std, at least this."""
    adapter: str = field(default="none", metadata={"method": "adapter", "max_length": 200})
    """The method that adapts to the new robot, by name (core/methods.py): none (the paper's p_rho
    alone), calibration (identify online, split the bias between p_rho and a 2-D reading offset,
    then train both if the probes fail: adapt/calibration.py), a plug-in's entry-point name, or a
    reference ``package.module:Class`` (docs/extending.md). finetune trains every network and runs
    as a baseline and in the transfer map only."""
    adapter_options: tuple[tuple[str, Any], ...] = field(default=(), metadata={"options": True})
    """Keyword arguments handed to the adapter's constructor (a mapping in YAML); built-ins take none."""
    identify_episodes: int = field(default=64, metadata=_rng(1, 100_000))
    """calibration: online-identification episodes whose pooled bias estimate starts the transfer."""
    calibration_init_std: float = field(default=0.1, metadata=_rng(1e-4, 10.0))
    """calibration: starting std of p_rho and of the offset's sampling distribution."""
    noise_tolerance: float = field(default=0.25, metadata=_rng(0.0, 1e6))
    """calibration: a new sensor whose identified noise covariance differs from the pretrained
    one by more than a factor (1 + this) along some axis gets a gain that matches it
    (adapt/sensor_fit.py); within it, readings pass unchanged. 1e6 turns the gain off."""
    noise_max_gain: float = field(default=2.0, metadata=_rng(1.0, 1e6))
    """calibration: the most the noise-matching gain may amplify the readings along any axis. A
    sensor quieter than that (relative to the pretrained noise) is not matched along its quiet
    axes: they pass unchanged and only its noisier axes are shrunk. (Matching a noiseless sensor
    exactly took a gain of 2.2e5, which amplified the odometry's error: success 0.0.)"""
    min_iterations: int = field(default=1, metadata=_rng(1, 10_000))
    """Train at least this many iterations (a start that solves the training task may not fit the
    others); calibration: at least this many probes, with a policy-gradient step between two."""


@dataclass(frozen=True)
class LearnerConfig:
    """The embedding learner and its PPO pretraining (learn/ppo.py)."""

    variant: str = field(default="separate", metadata={"choices": VARIANTS})
    """separate (the method) | combined (one id per task-hardware pair) | no_hardware | oracle."""
    z_task_dim: int = field(default=2, metadata=_rng(1, 64))
    """Dimension of z_t."""
    z_hw_dim: int = field(default=2, metadata=_rng(1, 64))
    """Dimension of z_e."""
    hidden: tuple[int, ...] = field(default=(64, 64), metadata=_rng(1, 4096))
    """Hidden layer sizes of policy, critic and inference network."""
    inference_window: int = field(default=5, metadata=_rng(1, 100))
    """Observations (and actions) q sees; at most observation_window."""
    episodes_per_iter: int = field(default=256, metadata=_rng(1, 100_000))
    """Episodes per iteration, balanced over the grid (learned ~2x faster per env step than 1024)."""
    lr: float = field(default=2e-3, metadata=_rng(1e-7, 1.0))
    """Adam learning rate of policy and critic."""
    lr_final_fraction: float = field(default=1.0, metadata=_rng(0.0, 1.0))
    """lr falls linearly to lr * this over max_env_steps (1.0: constant)."""
    embedding_lr: float = field(default=1e-2, metadata=_rng(1e-7, 10.0))
    """Adam learning rate of the task and hardware embeddings."""
    inference_lr: float = field(default=1e-3, metadata=_rng(1e-7, 1.0))
    """Adam learning rate of q."""
    epochs: int = field(default=4, metadata=_rng(1, 100))
    """PPO epochs per iteration (also the embeddings' steps)."""
    inference_epochs: int = field(default=2, metadata=_rng(1, 100))
    """q's own maximum-likelihood epochs per iteration."""
    minibatch: int = field(default=2048, metadata=_rng(1, 10_000_000))
    """Minibatch size in steps."""
    clip: float = field(default=0.2, metadata=_rng(0.01, 1.0))
    """PPO ratio clip (also for the embeddings' policy gradient)."""
    value_coef: float = field(default=0.5, metadata=_rng(0.0, 100.0))
    """Weight of the critic's squared error in the PPO loss."""
    advantage_norm: str = field(default="batch", metadata={"choices": ("batch", "cell")})
    """Advantages normalised per minibatch or per grid cell over the iteration."""
    gamma: float = field(default=0.99, metadata=_rng(0.0, 1.0))
    """Discount."""
    gae_lambda: float = field(default=0.95, metadata=_rng(0.0, 1.0))
    """GAE lambda."""
    alpha1: float = field(default=1e-2, metadata=_rng(0.0, 10.0))
    """Weight of the embeddings' entropy H[p(z | id)]."""
    alpha2: float = field(default=1e-2, metadata=_rng(0.0, 10.0))
    """Weight of log q(z | a, s^H) in the reward."""
    alpha3: float = field(default=1e-3, metadata=_rng(0.0, 10.0))
    """Weight of the policy entropy H[pi]."""
    log_q_clip: tuple[float, float] = field(default=(-10.0, 5.0), metadata=_rng(-1e3, 1e3))
    """log q is clipped to this range before it enters the reward."""
    position_scale: float = field(default=5.0, metadata=_rng(1e-3, 1e3))
    """Observed and true positions enter the networks divided by this (inputs O(1))."""
    init_log_std: float = field(default=-1.2, metadata=_rng(-5.0, 2.0))
    """Initial log-std of the policy's action noise."""
    embedding_init_spread: float = field(default=1.0, metadata=_rng(0.0, 10.0))
    """Embedding means start ~ N(0, spread^2): ids the policy tells apart from iteration one."""
    embedding_init_std: float = field(default=0.4, metadata=_rng(1e-3, 10.0))
    """Initial std of every embedding Gaussian."""
    hw_embedding_min_std: float = field(default=0.0, metadata=_rng(0.0, 5.0))
    """Floor of the hardware embedding's std (0: none but the networks' clamp). The z_e sampled
    each pretraining episode then differs from its profile's mean by at least about this much, so
    the policy learns to act on a z_e that is off by that: the error of an online estimate."""
    max_grad_norm: float = field(default=0.5, metadata=_rng(1e-3, 1e3))
    """Gradient-norm clip of the PPO step."""
    policy_lag: int = field(default=0, metadata=_rng(0, 1))
    """1: iteration k + 1 is rolled out with the weights before iteration k's update, beside that
    update (learn/lagged.py). 0: the paper's loop, each rollout with the newest weights."""
    torch_threads: int = field(default=1, metadata=_rng(1, 64))
    """Torch threads; results are bit-identical per CPU type and thread count."""
    max_env_steps: int = field(default=3_000_000, metadata=_rng(1, None))
    """Pretraining budget in training env steps."""
    success_target: float = field(default=0.95, metadata=_rng(0.0, 1.0))
    """Success every cell must reach (stopping rule and claims)."""
    eval_every: int = field(default=5, metadata=_rng(1, 10_000))
    """Iterations between stopping-rule evaluations."""
    eval_episodes: int = field(default=100, metadata=_rng(1, 100_000))
    """Screening episodes per cell of the stopping rule."""
    eval_min_train_success: float = field(default=0.9, metadata=_rng(0.0, 1.0))
    """Skip the evaluation while training success is below this (each screen costs as much
    wall time as about 3 iterations: the paper's seed 0 screened 8 times from 0.8, 7 of them
    failing, and solved at a training success of 0.945)."""
    eval_margin: float = field(default=0.02, metadata=_rng(0.0, 1.0))
    """A cell passes the screen at >= target + margin; cells within the margin get
    eval_confirm_episodes more and pass at >= target + margin / 2 pooled."""
    eval_confirm_episodes: int = field(default=400, metadata=_rng(0, 100_000))
    """Confirmation episodes for doubtful cells (0: screen only)."""


@dataclass(frozen=True)
class EvaluationConfig:
    """The final evaluation of every cell and its statistics."""

    episodes_per_cell: int = field(default=500, metadata=_rng(1, 1_000_000))
    """Episodes per (task, hardware) cell and seed."""
    bootstrap_reps: int = field(default=2000, metadata=_rng(10, 1_000_000))
    """Bootstrap replicates of every CI."""
    confidence: float = field(default=0.95, metadata=_rng(0.5, 0.999))
    """Confidence level of every CI."""
    saved_trajectories: int = field(default=8, metadata=_rng(0, 10_000))
    """Trajectories kept per cell for the figures."""
    max_batch: int = field(default=512, metadata=_rng(1, 100_000))
    """Episodes stepped together in one evaluation batch (sets how the noise is drawn)."""
    claim_target: float | None = field(default=None, metadata=_rng(0.0, 1.0))
    """Success every success claim must reach (None: learner.success_target); a grid may train past it."""


@dataclass(frozen=True)
class Config:
    """One experiment: tasks, robots, the pretraining grid, the transfer and every setting."""

    name: str
    """Label of the experiment."""
    tasks: tuple[TaskConfig, ...]
    """All tasks (the grid picks some by index)."""
    hardware: tuple[HardwareProfile, ...]
    """All robots: pretrained ones and new ones."""
    pretrain: GridConfig
    """The pretraining grid."""
    transfer: TransferConfig
    """The new robot(s)."""
    seeds: tuple[int, ...] = (0,)
    """Seeds run by default (``--seeds`` overrides)."""
    observation_window: int = field(default=5, metadata=_rng(1, 100))
    """Readings in the policy's observation (a memoryless policy plateaued near 0.9)."""
    reward_distance_scale: float = field(default=0.2, metadata=_rng(0.0, 100.0))
    """Reward per step: -scale * TRUE distance to the goal ..."""
    reward_inside_bonus: float = field(default=0.5, metadata=_rng(0.0, 100.0))
    """... plus this while TRULY inside the goal radius (without it PPO plateaued at ~0.9)."""
    physics: PhysicsConfig = PhysicsConfig()
    """PyBullet stepping."""
    learner: LearnerConfig = LearnerConfig()
    """Learner and pretraining."""
    evaluation: EvaluationConfig = EvaluationConfig()
    """Final evaluation."""
    identification: IdentificationConfig = IdentificationConfig()
    """Identification without training."""
    estimator: EstimatorConfig = EstimatorConfig()
    """Online identification's hardware estimator."""
    transfer_map: TransferMapConfig = TransferMapConfig()
    """Optional transfer map (``--transfer-map``)."""
    source: str = field(default="<memory>", compare=False)
    """Where the config was read from (not part of the hash)."""

    def profile(self, name: str) -> HardwareProfile:
        for hw in self.hardware:
            if hw.name == name:
                return hw
        raise KeyError(name)

    @property
    def pretrain_profiles(self) -> tuple[HardwareProfile, ...]:
        return tuple(self.profile(n) for n in self.pretrain.hardware)

    @property
    def pretrain_tasks(self) -> tuple[TaskConfig, ...]:
        return tuple(self.tasks[i] for i in self.pretrain.tasks)

    @property
    def new_hardware(self) -> tuple[str, ...]:
        """Every new profile: the transfer target first, then ``also_hardware``."""
        return (self.transfer.hardware, *self.transfer.also_hardware)

    @property
    def claim_target(self) -> float:
        """The success the claims compare with: evaluation.claim_target, else the stopping target."""
        t = self.evaluation.claim_target
        return self.learner.success_target if t is None else t

    @property
    def episode_length(self) -> int:
        return self.tasks[0].episode_length

    def to_dict(self, complete: bool = False) -> dict[str, Any]:
        """The config as plain data (config.yaml, the hash). Settings a config does not use are
        left out, so folders written before they existed still match (``complete``: kept, for
        overriding them)."""
        d = dataclasses.asdict(self)
        d.pop("source")
        d["transfer"]["adapter_options"] = options_dict(self.transfer.adapter_options)
        d["identification"]["method_options"] = {m: options_dict(o) for m, o in self.identification.method_options}
        if not complete:
            prune_unused_identification(d["identification"], self.identification)
        for section, key in () if complete else _ADDED_FIELDS:  # at their default: as before the field
            if d[section][key] == getattr(type(getattr(self, section)), key):
                d[section].pop(key)
        for hw in d["hardware"]:  # the shipped body is left out: the hash of such a config is unchanged
            if hw.get("body") is None:
                hw.pop("body", None)
            elif hw["body"].get("mass_scale") == 1.0:  # so is an unscaled mass (configs before the field)
                hw["body"].pop("mass_scale")
        return d

    @functools.cached_property
    def _hashed_values(self) -> dict[str, Any]:
        # Once per (frozen) config: hash() runs for every artifact a stage checks. Never handed out.
        return self.to_dict()

    def hash(self) -> str:
        """Stable hash of the experiment (the file path is not part of it), with the version of
        every plug-in method it names: a new release of a plug-in is a new experiment."""
        data = dict(self._hashed_values)
        plugins = plugin_versions(self)
        if plugins:  # built-in methods only: the hash of every config written before plug-ins
            data["plugin_versions"] = plugins
        bodies = body_files(self)
        if bodies:  # shipped bodies only: unchanged
            data["body_files"] = bodies
        blob = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


# Added after configs were hashed: left out of to_dict() at their default, so those hashes stay.
_ADDED_FIELDS = (("learner", "policy_lag"), ("learner", "hw_embedding_min_std"), ("evaluation", "claim_target"))


def options_dict(items: tuple[tuple[str, Any], ...]) -> dict[str, Any]:
    """A method's options as the plain mapping its constructor receives (lists for tuples)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in items}
