"""Schema of identification without training and of online identification's estimator
(the rest of the schema, and how fields declare their ranges: schema.py)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


BODY_WEIGHTINGS = ("posterior", "likeliest")
"""How a setting with the body fitted weighs the candidate bodies: by their posterior, or the
most likely one alone (DescriptorConfig.body_latent and .body_compensation)."""


def _rng(lo: float | None, hi: float | None) -> dict[str, Any]:
    return {"range": (lo, hi)}


@dataclass(frozen=True)
class DriveFitConfig:
    """The descriptor's drive fit (adapt/drive_fit.py): a differential robot's drive gain fitted
    from its headings as it drives, by one shadow body per candidate gain; the command odometry
    then drives at the fitted gain, and a stronger drive than the pretrained one is sent
    scaled-down commands (a weaker one scaled-up with ``compensate_up``). Left out of the config's
    dict and hash while ``gains`` is empty."""

    gains: tuple[float, ...] = field(default=(), metadata=_rng(0.05, 5.0))
    """Candidate drive gains (empty: no fit; the odometry assumes the robot's configured drive)."""
    prior_std: float = field(default=0.25, metadata=_rng(0.01, 10.0))
    """Std of the log-normal prior over the gain, around the pretrained gain 1.0 (mixed grid, as
    for the quantile below: 0.15 0.757 / 0.953 / 0.906; 0.25 0.823 / 0.950 / 0.899; 0.4 0.827 /
    0.943 / 0.883)."""
    compensation_quantile: float = field(default=0.5, metadata=_rng(0.01, 0.99))
    """Commands are scaled down by the gain at this quantile of the posterior. Mixed grid, 3 seeds
    x 100 robots, first episode, mean of 4 tasks (gain 1.4 / diff_new / heading bias 0.15):
    0.4 0.807 / 0.952 / 0.903; 0.5 0.823 / 0.950 / 0.899; 0.6 0.837 / 0.943 / 0.878; without the
    fit 0.105 / 0.957 / 0.911 (benchmarks/RESULTS.md, "Identification")."""
    reference: str = field(default="spec", metadata={"choices": ("spec", "episode_mean", "latent")})
    """The drive the policy knows, which commands are scaled to: ``spec``, the pretrained robots'
    spec sheet times their gain; ``episode_mean``, that times the mean of their per-episode drive
    draws (1 - jitter / 2 per axis, ActuatorConfig.speed_jitter / turn_jitter), the drive the
    policy was trained on where the pretraining weakens it at random; ``latent``, for a grid whose
    robots of a drive differ in their drive: the acting z_e carries the fitted drive (its top speed,
    within the pretrained robots' range) and the commands are scaled only to that drive (a slower
    turn rate than the pretrained robots' at that speed, or a drive outside their range). Left out
    of the config's dict and hash while ``spec``."""
    carry_over: bool = False
    """The carried-over episode starts from the first episode's posterior over the gain, as it
    does from its bias posterior (off: from the prior, the first steps at the pretrained gain
    again). Left out of the config's dict and hash while off."""
    compensate_up: bool = False
    """A weaker drive than the reference is sent scaled-up commands too, clipped at the policy's
    limit (+-1): they change only the commands below it (the turns and the approach). Off: commands
    are only ever scaled down. Left out of the config's dict and hash while off."""
    heading_refit: bool = False
    """``heading: path``: the heading bias is read at every step over every reading so far against
    the shadow of the gain the fit now puts most weight on (off: each reading's offset is added to
    running sums against the gain that led at that step, so the first steps' wrong gains stay in
    the estimate). The drive check (``path_lost_z``) is not applied with it: the leading shadow is
    the fitted drive. Left out of the config's dict and hash while off."""


@dataclass(frozen=True)
class DescriptorConfig:
    """The ``descriptor`` identifier (adapt/online.py): online identification that also reads a
    differential robot's heading bias while it stands, and each robot's noise level as it
    drives. Part of a config's hash only where ``descriptor`` is among the identifiers run."""

    stand_steps: int = field(default=2, metadata=_rng(0, 10))
    """Steps a differential robot stands at the start to read its heading (part of the episode)."""
    stand_z: float = field(default=1.0, metadata=_rng(0.0, 10.0))
    """... only when its first heading reading is more than this many pretrained heading-noise
    stds from 0 (0: every differential robot stands)."""
    heading_z: float = field(default=3.0, metadata=_rng(0.0, 10.0))
    """The heading bias read while standing is applied where this many standard errors from 0."""
    noise_weight: float = field(default=10.0, metadata=_rng(1.0, 10_000.0))
    """Pseudo-readings of the pretrained noise covariance in each robot's running estimate."""
    match_differential_noise: bool = False
    """Noise matching on differential robots too. Off: their residual also carries the command
    odometry's error (measured on mixed_extended's diff_new, 3 seeds: 0.957 without, 0.948 with)."""
    drive: DriveFitConfig = DriveFitConfig()
    """The drive fit of a differential robot (off while ``drive.gains`` is empty)."""
    heading: str = field(default="standing", metadata={"choices": ("standing", "path")})
    """Where a differential robot reads its heading bias: ``standing`` at the start (the stand
    settings above), or ``path``: at every step as it drives, against a shadow of its body sent
    the same commands (adapt/heading_fit.py; ``heading_z`` and ``noise_weight`` apply, the
    stand settings do not). Left out of the config's dict and hash while ``standing``."""
    path_lost_z: float = field(default=4.0, metadata=_rng(1.0, 100.0))
    """``heading: path``: the drive check's threshold, in standard errors. Where the heading offsets
    so far, regressed on how far the shadow has turned, have a slope this far from 0, or a spread
    this far (in normal stds of the chi-square) beyond the pretrained heading noise, the shadow
    does not turn as the robot does (a drive unlike its spec sheet, without the drive fit); the
    slot then keeps the readings from before its shadow turned."""
    odometry: str = field(default="command", metadata={"choices": ("command", "shadow")})
    """What a differential robot's position readings are read against: ``command``, the command
    odometry (a hand model of the drive) through the trained estimator, or ``shadow``: a shadow of
    its body at its spec sheet's drive (with the drive fit: at the fitted gain) sent the same
    commands, whose position is the robot's own, so that each reading minus it is the bias plus
    one draw of the sensor noise, and the bias posterior takes it as such (adapt/shadow_odometry.py).
    Holonomic robots keep the command odometry, which is exact for them. Left out of the config's
    dict and hash while ``command``."""
    shadow_turn_std: float = field(default=0.0, metadata=_rng(0.0, 10.0))
    """``odometry: shadow``: prior std of a correction of the shadows' turn rate, fitted per robot
    from its heading readings (their offset from the shadows' heading, regressed on how far the
    shadows have turned), by which each step of the shadows' path is turned. It reaches a turn
    rate between the drive fit's candidates, or off the spec sheet without them. 0: the shadows'
    path as it is. Left out of the config's dict and hash while 0."""
    shadow_speed_std: float = field(default=0.0, metadata=_rng(0.0, 10.0))
    """``odometry: shadow``: prior std of the robot's speed over its shadows' (a ratio, around 1),
    fitted per robot with its bias from the position readings: a drive whose speed and turn rate
    differ by other factors than the drive fit's one gain (husky_grid's per-episode jitter draws
    them apart). 0: the shadows' speed. Left out of the config's dict and hash while 0."""
    shadow_speed_same_prior: float = field(default=0.0, metadata=_rng(0.0, 0.999))
    """``shadow_speed_std`` > 0: prior probability that the robot drives at its shadows' speed.
    The ratio is then the evidence-weighted average of the fitted one and 1, so a robot whose path
    fits its shadows' keeps them as they are (0: always the fitted ratio). Left out of the config's
    dict and hash while 0 or while the ratio is off."""
    anchor: str = field(default="hull", metadata={"choices": ("hull", "profile")})
    """What z_e the policy acts with for a bias estimate: ``hull``, the calibration map's z_e at the
    estimate's nearest point of the pretrained range (the convex hull of the pretrained biases), the
    rest taken off the readings; ``profile``, the z_e mean of the nearest pretrained profile of the
    robot's drive (and body), the estimate's whole offset from that profile's bias taken off the
    readings: the robot then looks to the policy like a robot it was trained on. Left out of the
    config's dict and hash while ``hull``."""
    anchor_margin: float = field(default=0.0, metadata=_rng(0.0, 10.0))
    """``anchor: profile``: how much nearer (in bias units) another pretrained profile must be
    than the one a robot is anchored at before it is re-anchored there. A bias about as near to
    two profiles (the middle of the triangle) otherwise switches the policy's z_e and view between
    them from one step to the next. Left out of the config's dict and hash while ``hull``."""
    body: str = field(default="declared", metadata={"choices": ("declared", "fitted")})
    """A differential robot's body: ``declared``, its config's; or ``fitted``, read in the first
    episode as a class among the pretrained bodies of its drive, with its drive gain: the drive
    fit's candidates are every (body, gain) pair (adapt/drive_fit.py; needs ``drive.gains``), and
    the acting z_e takes each body's intercept by its posterior. Left out of the config's dict and
    hash while ``declared``."""
    body_latent: str = field(default="posterior", metadata={"choices": BODY_WEIGHTINGS})
    """``body: fitted``: the acting z_e's body intercept. ``posterior``: every candidate body's,
    weighted by its posterior (at even odds, halfway between them); ``likeliest``: the most likely
    body's alone, the body the drive compensation already acts for (on husky_grid up to 2 points
    worse: benchmarks/RESULTS.md, "Identification"). Left out of the config's dict and hash while
    ``posterior`` or while the body is declared."""
    body_compensation: str = field(default="likeliest", metadata={"choices": BODY_WEIGHTINGS})
    """``body: fitted``: the pretrained drive the commands are scaled to. ``likeliest``: the most
    likely body's; ``posterior``: every candidate body's, weighted by its posterior, as the acting
    z_e's intercept is by default (on husky_grid -1.3 to +0.8 points per task: benchmarks/RESULTS.md,
    "Identification"). Left out of the config's dict and hash while ``likeliest`` or
    while the body is declared."""


@dataclass(frozen=True)
class IdentificationConfig:
    """Identification of a new robot without gradient training (report section)."""

    inference_rounds: int = field(default=6, metadata=_rng(1, 1000))
    """Rounds of q pooling; each acts with the previous round's estimate."""
    inference_probes_per_round: int = field(default=16, metadata=_rng(1, 100_000))
    """Probe episodes per round whose last-step q estimates are averaged."""
    cem_iterations: int = field(default=6, metadata=_rng(1, 1000))
    """Generations of the cross-entropy search over z_e."""
    cem_population: int = field(default=32, metadata=_rng(2, 100_000))
    """Candidates per generation."""
    cem_episodes_per_candidate: int = field(default=4, metadata=_rng(1, 10_000))
    """Episodes scoring each candidate (mean return on the transfer task)."""
    cem_elite_fraction: float = field(default=0.25, metadata=_rng(0.01, 1.0))
    """Share of candidates kept as the elite."""
    cem_init_std_scale: float = field(default=1.5, metadata=_rng(0.01, 100.0))
    """Initial search std: this times the spread of the pretrained latents ..."""
    cem_init_std_floor: float = field(default=0.1, metadata=_rng(1e-4, 100.0))
    """... with the spread floored here first."""
    cem_min_std: float = field(default=0.02, metadata=_rng(1e-6, 100.0))
    """Lower bound of the search std after each generation."""
    eval_episodes: int = field(default=64, metadata=_rng(1, 100_000))
    """Episodes per task scoring each estimate on the curve."""
    methods: tuple[str, ...] = field(default=("online",), metadata={"method": "identifier", "max_length": 200})
    """The identifiers run on every new robot, by name (core/methods.py): online (the estimator
    section: z_e from the sensor stream at every step), q_pooling (q's estimate pooled over probe
    episodes), cem (a search over z_e), a plug-in's entry-point name or ``package.module:Class``.
    Each is a curve of success vs env steps on the robot in the report."""
    comparisons: tuple[str, ...] = field(default=("q_pooling", "cem"),
                                         metadata={"method": "identifier", "max_length": 200})
    """Identifiers run beside ``methods`` only with ``--baselines``: comparisons, not part of the
    default run (q pooling and CEM were 4.3 of the default run's 8.5 identification seconds)."""
    method_options: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...] = field(
        default=(), metadata={"method_options": True})
    """Keyword arguments of each identifier's constructor, by name (a mapping of mappings in YAML,
    e.g. ``{nearest: {episodes: 8}}``); only for identifiers of ``methods``; built-ins take none."""
    online_episodes: int = field(default=500, metadata=_rng(1, 100_000))
    """Fresh robots per task scoring online identification (first and carried-over episode)."""
    shortcut_episodes: int = field(default=64, metadata=_rng(1, 100_000))
    """Episodes per (profile, wrong z_e) pair of the no-shortcut test."""
    shortcut_min_r2: float = field(default=0.8, metadata=_rng(-1e6, 1.0))
    """Claim: the estimate's R^2 against the true profile at the last step is at least this."""
    descriptor: DescriptorConfig = DescriptorConfig()
    """Settings of the ``descriptor`` identifier."""

    def options_of(self, name: str) -> dict[str, Any]:
        """The options of identifier ``name`` (lists for tuples), {} when it has none."""
        for method, items in self.method_options:
            if method == name:
                return {k: list(v) if isinstance(v, tuple) else v for k, v in items}
        return {}

    def names(self, comparisons: bool) -> tuple[str, ...]:
        """The identifiers a run executes, in the report's order: with ``comparisons``
        (--baselines) first the ``comparisons`` not among ``methods``, then ``methods``."""
        return (*(c for c in self.comparisons if comparisons and c not in self.methods), *self.methods)

    @property
    def online(self) -> bool:
        """Online identification (and so the estimator stage and its no-shortcut test) is run."""
        return "online" in self.methods


@dataclass(frozen=True)
class EstimatorConfig:
    """The hardware estimator of online identification (adapt/estimator.py), trained after
    pretraining on the pretrained profiles with every pretrained network frozen."""

    hidden: tuple[int, ...] = field(default=(64, 64), metadata=_rng(1, 4096))
    """Hidden layers of the per-step factor network."""
    rounds: int = field(default=8, metadata=_rng(1, 1000))
    """Data-collection rounds; each refits on all data so far."""
    episodes_per_round: int = field(default=500, metadata=_rng(1, 100_000))
    """Episodes per round, round robin over the pretrained profiles."""
    bias_jitter: float = field(default=1.5, metadata=_rng(0.0, 50.0))
    """Each training episode's sensor bias moves uniformly within +-this per axis."""
    act_noise: float = field(default=0.5, metadata=_rng(0.0, 10.0))
    """The policy acts with a random same-drive pretrained z_e plus N(0, this^2): unrelated to the robot."""
    lr: float = field(default=3e-3, metadata=_rng(1e-7, 1.0))
    """Adam learning rate."""
    epochs: int = field(default=5, metadata=_rng(1, 1000))
    """Passes over all data per round (the estimator is warm-started from the previous round;
    20 passes fitted the paper's seed 0 no better than 5: R^2 0.969 both, online success within
    0.004 per task, at a third of the stage's time)."""
    minibatch: int = field(default=256, metadata=_rng(1, 1_000_000))
    """Episodes per gradient step."""
    min_log_std: float = field(default=-3.0, metadata=_rng(-20.0, 20.0))
    """Lower clamp of each factor's log-std."""
    max_log_std: float = field(default=2.0, metadata=_rng(-20.0, 20.0))
    """Upper clamp of each factor's log-std."""
    prior_std_scale: float = field(default=1.0, metadata=_rng(1e-3, 100.0))
    """Online prior: the same-drive centroid of the pretrained biases, their spread times this."""
    diff_accel_limit: float = field(default=5.0, metadata=_rng(1e-3, 1000.0))
    """m/s^2: differential odometry lets the forward speed follow the command this fast."""


def prune_unused_identification(d: dict[str, Any], ident: IdentificationConfig) -> None:
    """Leave settings a config does not use out of ``d`` (``ident`` as a dict, for the hash):
    the descriptor's where it is not run, its drive fit's while it has no gains, its heading's while
    it reads it standing, its odometry's while it is the command odometry, the shadow odometry's
    corrections while 0, its anchor while ``hull``, its body while ``declared``, the drive fit's
    reference, upward compensation, carry-over and heading refit while ``spec``, off, off and off. The hash of every config written before them stays."""
    if "descriptor" not in (*ident.methods, *ident.comparisons):
        d.pop("descriptor")
        return
    if not ident.descriptor.drive.gains:
        d["descriptor"].pop("drive")
    else:
        for key, off in {"reference": ident.descriptor.drive.reference == "spec",
                         "compensate_up": not ident.descriptor.drive.compensate_up,
                         "carry_over": not ident.descriptor.drive.carry_over,
                         "heading_refit": not ident.descriptor.drive.heading_refit}.items():
            if off:
                d["descriptor"]["drive"].pop(key)
    if ident.descriptor.heading == "standing":
        d["descriptor"].pop("heading")
        d["descriptor"].pop("path_lost_z")
    if ident.descriptor.odometry == "command":
        d["descriptor"].pop("odometry")
    dc = ident.descriptor
    unused = {"shadow_turn_std": not dc.shadow_turn_std, "shadow_speed_std": not dc.shadow_speed_std,
              "shadow_speed_same_prior": not (dc.shadow_speed_std and dc.shadow_speed_same_prior)}
    for key, off in unused.items():
        if off or dc.odometry == "command":
            d["descriptor"].pop(key)
    if dc.anchor == "hull":
        d["descriptor"].pop("anchor")
        d["descriptor"].pop("anchor_margin")
    if dc.body == "declared":
        d["descriptor"].pop("body")
    if dc.body == "declared" or dc.body_latent == "posterior":
        d["descriptor"].pop("body_latent")
    if dc.body == "declared" or dc.body_compensation == "likeliest":
        d["descriptor"].pop("body_compensation")
