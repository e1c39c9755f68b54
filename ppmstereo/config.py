"""The config API, as the commands and the docs import it: ``from ppmstereo.config import load_config``.

The code is the torch-free floor ``ppmstereo/spec/`` (schema, loader, migration, catalog); this
module is its public face, so that a user's scripts and the docs keep one import path.
"""

from ppmstereo.spec.errors import ConfigError
from ppmstereo.spec.loader import config_from_dict, load_config, plain, read_yaml_tree, to_yaml, with_updates
from ppmstereo.spec.migrate import MOVED_MEMORY_KEYS, RENAMED, current_key, migrate
from ppmstereo.spec.schema import (
    CONFIG_VERSION, DEFAULT_ROOTS, FROZEN_FILE_KEYS, AugmentConfig, Config, ContextConfig, CorrConfig, DataConfig,
    DatasetSpec, EncoderConfig, EvalConfig, LossConfig, MemoryConfig, ModelConfig, RunConfig, SyntheticConfig,
    TrainConfig, UpdateConfig, VDAConfig,
)

__all__ = [
    "CONFIG_VERSION", "DEFAULT_ROOTS", "FROZEN_FILE_KEYS", "MOVED_MEMORY_KEYS", "RENAMED", "AugmentConfig", "Config",
    "ConfigError", "ContextConfig", "CorrConfig", "DataConfig", "DatasetSpec", "EncoderConfig", "EvalConfig",
    "LossConfig", "MemoryConfig", "ModelConfig", "RunConfig", "SyntheticConfig", "TrainConfig", "UpdateConfig",
    "VDAConfig", "config_from_dict", "current_key", "load_config", "migrate", "plain", "read_yaml_tree", "to_yaml",
    "with_updates",
]
