"""The run configuration: one typed, validated tree (pydantic models); the only YAML reader of the project.

YAML files hold only what differs from the defaults. Loading is strict: unknown keys, wrong types (``lr: 3e-4``
is a number, ``lr: "3e-4"`` is refused) and cross-field violations fail at start-up with a ``ConfigError`` naming
the field's dotted path and what it allows. ``algorithm`` names a preset (the paper's four algorithms and the
Table II ablations) that sets the fields defining it; a file or ``--set`` may restate them, not contradict them.

- ``schema``: the models, ``ALGORITHMS``, ``ALGORITHM_DEFAULTS``, ``describe_fields`` (``--help``).
- ``loading``: files and ``--set`` items to a ``RunConfig``, the preset step, the sweep's ``without_preset``.
- ``yaml_safe``: the YAML reader (no tags, no duplicate keys, no alias bombs); ``errors``: ``ConfigError``.
"""

from edpc_ray.config.errors import ConfigError
from edpc_ray.config.loading import (
    config_from_dict,
    explicit_paths,
    load_config,
    parse_overrides,
    parse_value,
    preset_overrides,
    without_preset,
)
from edpc_ray.config.schema import (
    ALGORITHM_DEFAULTS,
    ALGORITHMS,
    DTYPES,
    MADDPG_UPDATE,
    NATURE_REWARDS,
    PAIRINGS,
    PARENT_SELECTIONS,
    SELECTION_FORMS,
    VALIDATION_REWARDS,
    VARIANTS,
    CurriculumConfig,
    EnvConfig,
    EvolutionConfig,
    IndividualConfig,
    LearnerConfig,
    RunConfig,
    describe_fields,
    json_like,
)

__all__ = [
    "ALGORITHMS",
    "ALGORITHM_DEFAULTS",
    "DTYPES",
    "MADDPG_UPDATE",
    "NATURE_REWARDS",
    "PAIRINGS",
    "PARENT_SELECTIONS",
    "SELECTION_FORMS",
    "VALIDATION_REWARDS",
    "VARIANTS",
    "ConfigError",
    "CurriculumConfig",
    "EnvConfig",
    "EvolutionConfig",
    "IndividualConfig",
    "LearnerConfig",
    "RunConfig",
    "config_from_dict",
    "describe_fields",
    "explicit_paths",
    "json_like",
    "load_config",
    "parse_overrides",
    "parse_value",
    "preset_overrides",
    "without_preset",
]  # fmt: skip
