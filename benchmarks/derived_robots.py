"""Robots derived from a config's own profiles, for probes on robots no config file names (the
bench's scenario robots are such: a base profile with a few settings changed).

    --derive 'dn_g14=diff_new:actuator.gain=1.4'          diff_new with a drive gain of 1.4
    --derive 'd0_fast=diff0:actuator.max_speed=2.0,sensor.heading_bias=0.15'
    --derive 'h28=husky_new:sensor.bias=[0.2, 0.8]'            a list value: commas inside [] kept
"""

from __future__ import annotations

import argparse
import copy
from collections.abc import Sequence

import yaml

from bullet_transfer.config import Config
from bullet_transfer.config.load import config_from_dict


def add_derive_argument(ap: argparse.ArgumentParser) -> None:
    """``--derive NAME=BASE:KEY=VALUE,...`` (repeatable), for :func:`with_derived`."""
    ap.add_argument("--derive", action="append", default=[], metavar="NAME=BASE:KEY=VALUE,...",
                    help="a robot derived from one of the config's profiles (benchmarks/derived_robots.py)")


def _split_settings(settings: str) -> list[str]:
    """``KEY=VALUE,KEY=VALUE`` split at the commas outside brackets, so a YAML list value stays whole."""
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(settings):
        depth += {"[": 1, "{": 1, "]": -1, "}": -1}.get(ch, 0)
        if ch == "," and depth == 0:
            parts.append(settings[start:i])
            start = i + 1
    return [*parts, settings[start:]]


def with_derived(cfg: Config, specs: Sequence[str]) -> Config:
    """``cfg`` with one more hardware profile per ``NAME=BASE:KEY=VALUE,...`` spec: BASE's settings
    with each dotted KEY set to VALUE (read as YAML), named NAME; validated as any config is."""
    if not specs:
        return cfg
    data = cfg.to_dict(complete=True)
    data["hardware"] = list(data["hardware"])
    by = {h["name"]: h for h in data["hardware"]}
    for spec in specs:
        name, _, rest = spec.partition("=")
        base, _, settings = rest.partition(":")
        if not name or base not in by:
            raise SystemExit(f"--derive {spec!r}: NAME=BASE:KEY=VALUE,... with BASE one of {sorted(by)}")
        robot = copy.deepcopy(by[base])
        robot["name"] = name
        for setting in filter(None, _split_settings(settings)):
            key, _, value = setting.partition("=")
            *path, leaf = key.split(".")
            node = robot
            for part in path:
                node = node.setdefault(part, {})
            node[leaf] = yaml.safe_load(value)
        data["hardware"].append(robot)
    return config_from_dict(data, f"{cfg.source} + derived robots")
