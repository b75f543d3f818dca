"""Model files: the frozen configuration of one vehicle-bridge scenario.

A model file is TOML with the sections ``scenario``, ``vehicle``, ``bridge``, ``road``,
``engine``, ``measurement`` (required) and ``inference`` (optional, kept raw and validated by
the inference layer). SI units throughout (see ``docs/model.md``). Every problem in a file is
reported as one :class:`~vbi_bayes.errors.ConfigError` line of the form
``<source>: [section] key: problem``; validation stops at the first problem.
"""

from vbi_bayes.config.files import (  # noqa: F401
    PRESET_DIR,
    apply_overrides,
    available_presets,
    load_model,
    model_to_dict,
    model_to_toml,
    parse_with_overrides,
)
from vbi_bayes.config.model import (  # noqa: F401
    COUPLINGS,
    NOISE_KINDS,
    ROAD_CLASSES,
    BridgeConfig,
    DamageZone,
    EngineConfig,
    HalfCarConfig,
    MeasurementConfig,
    Model,
    MovingForceConfig,
    QuarterCarConfig,
    RoadConfig,
    ScenarioConfig,
    SprungMassConfig,
    VehicleConfig,
)
from vbi_bayes.config.rules import (  # noqa: F401
    _RULES,
    BRIDGE_KEYS,
    ENGINE_KEYS,
    MEASUREMENT_KEYS,
    REQUIRED_SECTIONS,
    ROAD_KEYS,
    SCENARIO_KEYS,
    SECTION_KEYS,
    VALID_SECTIONS,
    VEHICLE_CLASSES,
    VEHICLE_KEYS,
    VEHICLE_TYPES,
    parse_model,
)

__all__ = [
    "BRIDGE_KEYS",
    "COUPLINGS",
    "ENGINE_KEYS",
    "MEASUREMENT_KEYS",
    "NOISE_KINDS",
    "PRESET_DIR",
    "REQUIRED_SECTIONS",
    "ROAD_CLASSES",
    "ROAD_KEYS",
    "SCENARIO_KEYS",
    "SECTION_KEYS",
    "VALID_SECTIONS",
    "VEHICLE_CLASSES",
    "VEHICLE_KEYS",
    "VEHICLE_TYPES",
    "BridgeConfig",
    "DamageZone",
    "EngineConfig",
    "HalfCarConfig",
    "MeasurementConfig",
    "Model",
    "MovingForceConfig",
    "QuarterCarConfig",
    "RoadConfig",
    "ScenarioConfig",
    "SprungMassConfig",
    "VehicleConfig",
    "apply_overrides",
    "available_presets",
    "load_model",
    "model_to_dict",
    "model_to_toml",
    "parse_model",
    "parse_with_overrides",
]
