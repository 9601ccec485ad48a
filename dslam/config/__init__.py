"""Typed, frozen run configuration: schema (:mod:`.schema`) and loader (:mod:`.loader`).

Typical use::

    from dslam.config import load_config
    cfg = load_config("configs/carpark.yaml", ["noise.range_std_m=0.2"])
"""

from .loader import (
    ConfigError,
    apply_overrides,
    config_from_dict,
    config_hash,
    config_to_dict,
    dump_config,
    flat_keys,
    load_config,
    load_yaml_tree,
    parse_yaml_value,
    replace_path,
)
from .schema import (
    AssocConfig,
    Config,
    DataConfig,
    FilterConfig,
    LossConfig,
    MotionConfig,
    NetConfig,
    NoiseConfig,
    OutputConfig,
    RecoverConfig,
    SensorConfig,
    SimConfig,
    TrainConfig,
)

__all__ = [
    "ConfigError",
    "apply_overrides",
    "config_from_dict",
    "config_hash",
    "config_to_dict",
    "dump_config",
    "flat_keys",
    "load_config",
    "load_yaml_tree",
    "parse_yaml_value",
    "replace_path",
    "Config",
    "DataConfig",
    "SimConfig",
    "MotionConfig",
    "SensorConfig",
    "NoiseConfig",
    "AssocConfig",
    "FilterConfig",
    "NetConfig",
    "LossConfig",
    "TrainConfig",
    "OutputConfig",
    "RecoverConfig",
]
