"""Plug-ins that fail in each way a user's might (tests/test_open_testbed.py names them as
``plugins_broken:Class``, with this folder on PYTHONPATH)."""

from __future__ import annotations

import torch

from bullet_transfer.adapt import Adaptation, Estimate, Identification, latent_distribution


class _Base:
    needs_estimator = False
    freezes_pretrained = True


class Raises(_Base):
    def adapt(self, ctx):
        raise RuntimeError("the robot is on fire")


class WrongType(_Base):
    def adapt(self, ctx):
        return {"z_e": [0.0, 0.0]}


class NaNLatent(_Base):
    def adapt(self, ctx):
        dim = ctx.model.spec.z_hw_dim
        return Adaptation(latent_distribution(torch.full((dim,), float("nan")), torch.ones(dim)), 0, False)


class NotAnAdapter:
    def fit(self, ctx):
        return None


class TrainsEverything(_Base):
    freezes_pretrained = False

    def adapt(self, ctx):
        raise AssertionError("never called: refused before the run")


class CentroidIdentifier:
    """A well-behaved identifier: the mean pretrained z_e, without touching the robot."""

    needs_estimator = False

    def identify(self, ctx):
        return Identification([Estimate(0, ctx.model.hw_embedding.mean.detach()[:len(ctx.cfg.pretrain.hardware)].mean(0))])


class NaNIdentifier(CentroidIdentifier):
    def identify(self, ctx):
        return Identification([Estimate(0, torch.full((ctx.model.spec.z_hw_dim,), float("inf")))])


raise_on_import = False
