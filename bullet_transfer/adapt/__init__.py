"""The methods that act on a new robot, each registered by name: adapters (train something
robot-specific with the pretrained networks frozen: the paper's p_rho ``none``, ``calibration``,
and the ``finetune`` baseline) and identifiers (no gradient step: ``q_pooling``, ``cem``,
``online``). Plug-ins: docs/extending.md.

Layer: between learn/ (the learner) and pipeline/ (the run folder's stages).
"""

from bullet_transfer.adapt.base import (Adaptation, AdaptContext, Adapter, Estimate, Identification, Identifier,
                                        latent_distribution)
from bullet_transfer.adapt.registry import (make_adapter, make_identifiers, method_class, register_adapter,
                                            register_identifier, run_adapter, run_identifier)
from bullet_transfer.envs.correction import ObservationCorrection

__all__ = ["Adaptation", "AdaptContext", "Adapter", "Estimate", "Identification", "Identifier", "ObservationCorrection",
           "latent_distribution", "make_adapter", "make_identifiers", "method_class", "register_adapter",
           "register_identifier", "run_adapter", "run_identifier"]
