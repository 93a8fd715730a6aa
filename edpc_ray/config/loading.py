"""From YAML files and ``--set`` items to a validated RunConfig; the algorithm's preset is resolved here, once.

A preset (``ALGORITHMS``) is what an algorithm *is*: it fills the fields it names, and a file or ``--set`` may
restate them but not contradict them (``algorithm=maddpg`` with ``learner.variant=ra_maddpg`` fails, naming both).
``ALGORITHM_DEFAULTS`` are what an algorithm brings but a user may change (the baselines' K = 1).
The one exception is a sweep over ``algorithm``: its base config's explicit settings then win over each swept
algorithm's preset (``without_preset`` / ``explicit_paths``), and the sweep prints them (``preset_overrides``).
"""

from __future__ import annotations

import copy
import typing
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from edpc_ray.config.errors import ConfigError, config_error
from edpc_ray.config.schema import ALGORITHM_DEFAULTS, ALGORITHMS, SECTIONS, RunConfig, flatten, json_like
from edpc_ray.config.yaml_safe import safe_load

DEFAULT_ALGORITHM = "edpc"


def parse_value(text: str, where: str | None = None) -> Any:
    """A ``--set`` value: YAML scalar or flow list (``3``, ``1e-3``, ``true``, ``[3, 6]``, ``cuda``).

    ``where`` names the value in errors (``--set learner.hidden=[8``); the default is the text itself.
    """
    return safe_load(text, where or f"value {text!r}", lines=False)


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``--set key=value`` items -> {dotted path: value}; a later item for the same path wins."""
    parsed: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set expects key=value, got {item!r}")
        parsed[key.strip()] = parse_value(text, f"--set {item}")
    return parsed


def _set_dotted(tree: dict[str, Any], path: str, value: Any) -> None:
    keys = path.split(".")
    node = tree
    for i, key in enumerate(keys[:-1]):
        child = node.setdefault(key, {})
        if not isinstance(child, dict):
            raise ConfigError(f"{'.'.join(keys[: i + 1])} must be a section (mapping), got {child!r} (setting {path})")
        node = child
    node[keys[-1]] = value


_ABSENT = object()


def _get_dotted(tree: dict[str, Any], path: str) -> Any:
    """The value at ``path``, or ``_ABSENT``."""
    node: Any = tree
    for key in path.split("."):
        if not isinstance(node, dict) or key not in node:
            return _ABSENT
        node = node[key]
    return node


def _contradiction(algorithm: str, path: str, given: Any, preset: Any) -> str:
    agree = [a for a, p in ALGORITHMS.items() if p.get(path, _ABSENT) == given and isinstance(given, bool) ==
             isinstance(p.get(path), bool)]  # fmt: skip
    hint = f" (algorithms with {path}={json_like(given)}: {', '.join(agree)})" if agree else ""
    return (
        f"{path}={json_like(given)} contradicts algorithm={algorithm}, whose preset sets "
        f"{path}={json_like(preset)}: drop the setting or choose another algorithm{hint}"
    )


def config_from_dict(
    tree: dict[str, Any], overrides: dict[str, Any] | None = None, *, check_preset: bool = False
) -> RunConfig:
    """Merge ``overrides`` (dotted paths) into ``tree``, fill the algorithm's preset, build and validate.

    ``check_preset``: a value in ``tree`` or ``overrides`` that differs from the algorithm's preset is an error
    (``load_config`` checks what a user wrote). Off, such a value stays: a stored config (``config.json``, an
    actor's copy) is rebuilt as it was, and a sweep point keeps the base's explicit settings.
    """
    if not isinstance(tree, dict):
        raise ConfigError(f"a config must be a mapping of sections, got {type(tree).__name__}")
    tree = copy.deepcopy(tree)
    for path, value in (overrides or {}).items():
        _set_dotted(tree, path, value)
    algorithm = tree.get("algorithm", DEFAULT_ALGORITHM)
    if not isinstance(algorithm, str) or algorithm not in ALGORITHMS:
        raise ConfigError(f"algorithm must be one of {', '.join(ALGORITHMS)}; got {algorithm!r}")
    conflicts = []
    for path, value in ALGORITHMS[algorithm].items():
        given = _get_dotted(tree, path)
        if given is _ABSENT:
            _set_dotted(tree, path, value)
        elif check_preset and (given != value or isinstance(given, bool) != isinstance(value, bool)):
            conflicts.append(_contradiction(algorithm, path, given, value))
    for path, value in ALGORITHM_DEFAULTS.get(algorithm, {}).items():
        if _get_dotted(tree, path) is _ABSENT:
            _set_dotted(tree, path, value)
    if conflicts:
        _validate(tree, fields_only=True)  # a value that is wrong in itself is reported as such
        raise ConfigError("; ".join(conflicts))
    return _validate(tree)


def _validate(tree: dict[str, Any], fields_only: bool = False) -> RunConfig:
    """RunConfig from a complete tree; ``fields_only`` skips the checks across sections."""
    try:
        return RunConfig.model_validate(tree, context={"fields_only": fields_only})
    except ValidationError as err:
        raise config_error(err, SECTIONS) from None


def _read_tree(path: Path) -> dict[str, Any]:
    """A config file's mapping ({} for an empty file); ConfigError naming the file when it cannot be."""
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not UTF-8 text (byte {err.start + 1}: {err.reason})") from None
    except OSError as err:
        raise ConfigError(f"config file {path} cannot be read: {err.strerror or err}") from None
    tree = safe_load(text, str(path)) or {}
    if not isinstance(tree, dict):
        raise ConfigError(f"{path} must hold a mapping at the top level")
    return tree


def load_config(
    path: str | Path | None = None,
    overrides: list[str] | dict[str, Any] | None = None,
    *,
    check_preset: bool = True,
) -> RunConfig:
    """Read a YAML file (or the defaults when None) and apply ``--set key=value`` overrides.

    ``check_preset=False`` only for the base of a sweep over ``algorithm`` (see ``config_from_dict``)."""
    tree = {} if path is None else _read_tree(Path(path))
    if isinstance(overrides, list):
        overrides = parse_overrides(overrides)
    return config_from_dict(tree, overrides, check_preset=check_preset)


def explicit_paths(path: str | Path | None = None, overrides: list[str] | None = None) -> set[str]:
    """The dotted paths a config file and ``--set`` items set themselves (not filled from defaults or a preset)."""
    tree = {} if path is None else _read_tree(Path(path))
    for key, value in parse_overrides(overrides or []).items():
        _set_dotted(tree, key, value)
    return set(flatten(tree))


def without_preset(tree: dict[str, Any], keep: typing.Iterable[str] = ()) -> dict[str, Any]:
    """``tree`` without ``algorithm`` and the fields any preset sets, so that another algorithm's preset applies.

    ``keep``: dotted paths the user set explicitly (``explicit_paths``); they stay and win (a sweep's base).
    """
    out = copy.deepcopy(tree)
    out.pop("algorithm", None)
    presets = (*ALGORITHMS.values(), *ALGORITHM_DEFAULTS.values())
    for path in {p for preset in presets for p in preset} - set(keep):
        section, key = path.split(".")
        out.get(section, {}).pop(key, None)
    return out


def preset_overrides(config: RunConfig, explicit: typing.Iterable[str]) -> list[str]:
    """The explicit settings of ``config`` that override what its algorithm's preset sets, described."""
    flat, preset = config.flat(), ALGORITHMS[config.algorithm]
    return [
        f"{p}={flat[p]!r} (set explicitly) overrides algorithm={config.algorithm}'s preset {p}={preset[p]!r}"
        for p in sorted(set(explicit) & set(preset))
        if flat[p] != preset[p]
    ]
