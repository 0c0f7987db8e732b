"""The run configuration: YAML read strictly, validated into frozen typed sections.

``schema`` (the dataclasses, units and ranges) <- ``checks`` (across fields, and what
they derive) <- ``loader`` (YAML onto the schema); ``reader`` is the bounded, strict
YAML reader and ``fault_plan`` the parser of ``inject.faults``. The names below are
the package's public API::

    from rt_ctrl.config import load_config
    cfg = load_config("configs/hil.yaml", ["controller.L=60"])
"""

from rt_ctrl.config.loader import (
    apply_overrides,
    config_from_bytes,
    config_to_dict,
    describe_fields,
    load_config,
    parse_config,
    parse_override,
)
from rt_ctrl.config.schema import (
    BranchConfig,
    CanBusConfig,
    Config,
    ControllerConfig,
    DriverConfig,
    EncoderConfig,
    EncoderLinkConfig,
    InjectConfig,
    LawSections,
    LoopConfig,
    ModelConfig,
    PlantConfig,
    ReferenceConfig,
    RtConfig,
    SafetyConfig,
)

__all__ = [
    "BranchConfig",
    "CanBusConfig",
    "Config",
    "ControllerConfig",
    "DriverConfig",
    "EncoderConfig",
    "EncoderLinkConfig",
    "InjectConfig",
    "LawSections",
    "LoopConfig",
    "ModelConfig",
    "PlantConfig",
    "ReferenceConfig",
    "RtConfig",
    "SafetyConfig",
    "apply_overrides",
    "config_from_bytes",
    "config_to_dict",
    "describe_fields",
    "load_config",
    "parse_config",
    "parse_override",
]
