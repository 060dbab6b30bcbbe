"""Experiment configuration: the schema (``schema.py``) and its validating loader (``load.py``)."""

from .body import BodyConfig, sim_body
from .load import ConfigError, config_from_dict, load_config, resolve_config_path, with_overrides
from .schema import (DRIVES, MAX_SEED, VARIANTS, ActuatorConfig, Config, EstimatorConfig, EvaluationConfig, GridConfig,
                     HardwareProfile, IdentificationConfig, LearnerConfig, PhysicsConfig, SensorConfig,
                     TaskConfig, TransferConfig, TransferMapConfig)

__all__ = ["ActuatorConfig", "BodyConfig", "Config", "ConfigError", "DRIVES", "EstimatorConfig", "EvaluationConfig",
           "GridConfig", "HardwareProfile", "IdentificationConfig", "LearnerConfig", "MAX_SEED", "PhysicsConfig",
           "SensorConfig", "TaskConfig", "TransferConfig", "TransferMapConfig", "VARIANTS",
           "config_from_dict", "load_config", "resolve_config_path", "sim_body", "with_overrides"]
