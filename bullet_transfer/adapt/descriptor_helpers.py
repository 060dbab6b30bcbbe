"""The descriptor's helpers for an online rollout (adapt/online.py's run_online and
evaluate_online): the drive fit, the shadow odometry and the path heading an identifier's modes
name, built once on a batch and closed with it."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from bullet_transfer.config import Config
from bullet_transfer.config.identification import DescriptorConfig
from bullet_transfer.adapt.drive_fit import DriveFit, fit_settings, pretrained_bodies
from bullet_transfer.adapt.heading_fit import PathHeading
from bullet_transfer.adapt.shadow_odometry import ShadowOdometry
from bullet_transfer.envs.nav_batch import NavBatch


@contextlib.contextmanager
def descriptor_helpers(batch: NavBatch, cfg: Config, modes: dict) -> Iterator[dict]:
    """run_online's keyword arguments from an identifier's ``modes(cfg)``, with the helpers they
    name built on ``batch`` (and closed on the way out). ``drive`` (a DriveFitConfig; no gains: no
    fit): one DriveFit, fitted anew in every episode. ``shadow_odometry`` True: one ShadowOdometry
    (on the drive fit's shadows, where it is on; ``shadow_turn_std``, ``shadow_speed_std`` and
    ``shadow_speed_same_prior`` its corrections). ``heading_path`` True: one PathHeading
    (``heading_z`` and ``noise_prior_weight`` its settings; the shadow odometry's spec-sheet
    shadows serve it too, where it has them), read anew in every episode. ``drive_fit`` given as a
    callable (batch -> DriveFit: a subclass with another posterior over the gains, say) is built on
    ``batch`` in place of ``drive``'s. ``body_fitted`` True: the drive fit's candidates are every
    pretrained body of the drive at every gain (the body read, not declared; ``body_compensation``
    which of their drives the commands are scaled to)."""
    modes = dict(modes)
    drive, path = modes.pop("drive", None), modes.pop("heading_path", False)
    build_fit = modes.pop("drive_fit") if callable(modes.get("drive_fit")) else None
    shadow, bodies = modes.pop("shadow_odometry", False), modes.pop("body_fitted", False)
    body_compensation = modes.pop("body_compensation", DescriptorConfig.body_compensation)
    corrections = {"turn_std": modes.pop("shadow_turn_std", 0.0), "speed_std": modes.pop("shadow_speed_std", 0.0),
                   "speed_same_prior": modes.pop("shadow_speed_same_prior", 0.0)}
    try:
        if build_fit is not None:
            modes["drive_fit"] = build_fit(batch)
        elif drive is not None and drive.gains:
            modes["drive_fit"] = DriveFit(batch, *fit_settings(drive, cfg.pretrain_profiles),
                                          bodies=pretrained_bodies(cfg.pretrain_profiles) if bodies else None,
                                          body_compensation=body_compensation)
        if shadow:
            modes["odometry"] = ShadowOdometry(batch, cfg.estimator.diff_accel_limit, modes.get("drive_fit"),
                                               **corrections)
        if path:
            modes["path_heading"] = PathHeading.from_config(
                batch, cfg, modes.get("heading_z", 3.0),
                modes.get("noise_prior_weight") or DescriptorConfig.noise_weight, modes.get("drive_fit"),
                modes["odometry"].shadow if shadow else None)
        yield modes
    finally:
        for helper in ("odometry", "path_heading", "drive_fit"):
            if modes.get(helper) is not None:
                modes[helper].close()
