"""The run configuration: one typed, validated tree; the only YAML reader of the project.

YAML files hold only what differs from the defaults. Loading is strict: unknown keys, wrong types and
cross-field violations fail at start-up with the field's dotted path. ``algorithm`` names a preset (the paper's
four algorithms and the Table II ablations) that fills every field the file does not set itself.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from edpc_ray.envs.food_collection import GameConfig

VARIANTS = ("maddpg", "r_maddpg", "a_maddpg", "ra_maddpg")
PARENT_SELECTIONS = ("proportionate", "top_n")
SELECTION_FORMS = ("monotone", "paper")
PAIRINGS = ("with_replacement", "distinct")
VALIDATION_REWARDS = ("noisy", "true")
DTYPES = ("float32", "bfloat16")
NATURE_REWARDS = ("online", "target")


class ConfigError(ValueError):
    """A config value is invalid; the message names the dotted path and what is allowed."""


def _fail(msg: str) -> typing.NoReturn:
    raise ConfigError(msg)


@dataclass(frozen=True, kw_only=True)
class LearnerConfig:
    """RA-MADDPG and its variants (paper section III; defaults from the public MADDPG/EPC/R-MADDPG code)."""

    variant: str = "ra_maddpg"  # maddpg | r_maddpg (MLP nets) | a_maddpg (EPC) | ra_maddpg (attention)
    hidden: int = 64  # width of every hidden layer and embedding
    lr_actor: float = 1e-3
    lr_critic: float = 1e-2
    lr_nature: float = 1e-3
    gamma: float = 0.95
    tau: float = 0.01  # Polyak rate of the target networks
    batch_size: int = 1024
    update_every: int = 100  # one update of all agents per this many collected transitions (joint steps)
    warmup_transitions: int = 25_600  # transitions in the replay before the first update
    grad_clip: float = 0.5  # per-agent gradient-norm clip
    logit_penalty: float = 1e-3  # actor regulariser on the policy's logits
    nature_lambda: float = 1.0  # lambda of the nature loss MSE(r^, r~) + lambda * mean(r^)
    nature_reward: str = "online"  # which Nat gives the critic target's reward (eq. 11): online | target (Nat')
    replay_capacity: int = 1_000_000  # transitions (joint steps of one game)
    dtype: str = "auto"  # auto (bf16 where native: CUDA, avx512_bf16 or AMX; else fp32) | float32 | bfloat16
    food_relations: bool = False  # attention: each food also carries the nearest other agent's distance to it
    entity_embed: int = 0  # attention: width of the per-entity embedding keys/values come from (0: linear keys)

    def __post_init__(self) -> None:
        _choice("learner.variant", self.variant, VARIANTS)
        _choice("learner.dtype", self.dtype, ("auto", *DTYPES))
        _choice("learner.nature_reward", self.nature_reward, NATURE_REWARDS)
        if self.entity_embed < 0:
            _fail(f"learner.entity_embed must be >= 0 (0 = linear keys), got {self.entity_embed}")
        for name in ("hidden", "batch_size", "update_every", "replay_capacity"):
            _positive(f"learner.{name}", getattr(self, name))
        for name in ("lr_actor", "lr_critic", "lr_nature", "grad_clip"):
            _positive(f"learner.{name}", getattr(self, name))
        _in_range("learner.gamma", self.gamma, 0.0, 1.0)
        _in_range("learner.tau", self.tau, 0.0, 1.0)
        if self.warmup_transitions < 0:
            _fail(f"learner.warmup_transitions must be >= 0, got {self.warmup_transitions}")
        if self.nature_lambda < 0 or self.logit_penalty < 0:
            _fail("learner.nature_lambda and learner.logit_penalty must be >= 0")

    @property
    def attention(self) -> bool:
        return self.variant in ("a_maddpg", "ra_maddpg")

    @property
    def nature(self) -> bool:
        return self.variant in ("r_maddpg", "ra_maddpg")


@dataclass(frozen=True, kw_only=True)
class IndividualConfig:
    """How one individual (an agent set and its games) runs."""

    n_envs: int = 32  # B parallel games
    device: str = "cpu"  # cpu | cuda | cuda:N
    torch_threads: int = 1  # torch.set_num_threads in each individual actor
    num_cpus: float = 0.0  # Ray CPU share of each individual actor; 0 = auto: min(1, cluster CPUs / K)

    def __post_init__(self) -> None:
        _positive("individual.n_envs", self.n_envs)
        _positive("individual.torch_threads", self.torch_threads)
        if not self.num_cpus >= 0:
            _fail(f"individual.num_cpus must be >= 0 (0 = auto), got {self.num_cpus!r}")
        if not re.fullmatch(r"cpu|cuda(:\d+)?", self.device):
            _fail(f"individual.device must be 'cpu', 'cuda' or 'cuda:N', got {self.device!r}")


@dataclass(frozen=True, kw_only=True)
class EvolutionConfig:
    """How stage s+1's population is bred from stage s (Algorithm 1 lines 4-14, Algorithm 2)."""

    population_size: int = 3  # K
    parent_selection: str = "proportionate"  # proportionate (eq. 16) | top_n (EPC)
    selection_alpha: float = 3.0  # alpha of eq. 16
    selection_form: str = "monotone"  # monotone: x = r_A | paper: x = |r_A| (see evolution.py)
    top_n: int = 2  # EPC's number of parents
    pairing: str = "with_replacement"  # top_n's pairs: with_replacement (a set may pair with itself) | distinct
    mutation: bool = True  # reward-guided mutation (Algorithm 2)
    mutation_prob: float = 0.25  # mu
    validation_episodes: int = 25  # T_m
    validation_rewards: str = "noisy"  # what validation sees: noisy (deployment) | true
    test_episodes: int = 10_000  # T_o, in the noise-free game

    def __post_init__(self) -> None:
        _positive("evolution.population_size", self.population_size)
        _choice("evolution.parent_selection", self.parent_selection, PARENT_SELECTIONS)
        _choice("evolution.selection_form", self.selection_form, SELECTION_FORMS)
        _choice("evolution.pairing", self.pairing, PAIRINGS)
        _choice("evolution.validation_rewards", self.validation_rewards, VALIDATION_REWARDS)
        _positive("evolution.top_n", self.top_n)
        if self.pairing == "distinct" and self.top_n < 2:
            _fail(f"evolution.pairing=distinct needs evolution.top_n >= 2, got {self.top_n}")
        _in_range("evolution.mutation_prob", self.mutation_prob, 0.0, 1.0)
        _positive("evolution.validation_episodes", self.validation_episodes)
        _positive("evolution.test_episodes", self.test_episodes)
        if self.selection_alpha < 0:
            _fail(f"evolution.selection_alpha must be >= 0, got {self.selection_alpha}")


@dataclass(frozen=True, kw_only=True)
class CurriculumConfig:
    """The stages: game sizes and training episodes per stage (the paper: 3 -> 6 -> 12; 1e5, 5e4, 5e4)."""

    enabled: bool = True  # False: train the last stage's N directly for the sum of all episodes (MADDPG baselines)
    stage_agents: tuple[int, ...] = (3, 6, 12)
    stage_episodes: tuple[int, ...] = (100_000, 50_000, 50_000)

    def __post_init__(self) -> None:
        if not self.stage_agents:
            _fail("curriculum.stage_agents must list at least one stage")
        if len(self.stage_agents) != len(self.stage_episodes):
            _fail(
                f"curriculum.stage_episodes must have one entry per stage ({len(self.stage_agents)}), "
                f"got {len(self.stage_episodes)}"
            )
        for s, (n, e) in enumerate(zip(self.stage_agents, self.stage_episodes, strict=True)):
            if n < 1 or e < 1:
                _fail(f"curriculum stage {s}: agents and episodes must be >= 1, got {n} and {e}")
            if s and n != 2 * self.stage_agents[s - 1]:
                _fail(f"curriculum.stage_agents must double each stage (P1' u P2'), got {list(self.stage_agents)}")

    @property
    def stages(self) -> tuple[tuple[int, int], ...]:
        """(agents, episodes) per stage actually trained."""
        if self.enabled:
            return tuple(zip(self.stage_agents, self.stage_episodes, strict=True))
        return ((self.stage_agents[-1], sum(self.stage_episodes)),)


@dataclass(frozen=True, kw_only=True)
class RunConfig:
    """A whole EDPC (or baseline) run."""

    name: str = "edpc"  # MLflow experiment name
    algorithm: str = "edpc"  # edpc | epc | maddpg | r_maddpg | ra_epc | ra_epc_mutation (presets: ALGORITHMS)
    seed: int = 0
    tracking_uri: str = ""  # "" = MLFLOW_TRACKING_URI or sqlite:///<cwd>/mlflow.db
    storage_path: str = "edpc_runs"  # checkpoints: a local path or a pyarrow filesystem URI
    results_dir: str = ""  # "" = off; else each finished run writes <results_dir>/<name>/<record>.json (results.py)
    progress_every_s: float = 10.0  # seconds between progress lines
    env: GameConfig = field(default_factory=GameConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    individual: IndividualConfig = field(default_factory=IndividualConfig)
    evolution: EvolutionConfig = field(default_factory=EvolutionConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)

    def __post_init__(self) -> None:
        _choice("algorithm", self.algorithm, tuple(ALGORITHMS))
        if not re.fullmatch(r"[A-Za-z0-9_.\-]+", self.name):
            _fail(f"name must be letters, digits, '_', '-' or '.', got {self.name!r}")
        if self.evolution.parent_selection == "top_n" and self.evolution.top_n > self.evolution.population_size:
            _fail(
                f"evolution.top_n ({self.evolution.top_n}) must be <= evolution.population_size "
                f"({self.evolution.population_size})"
            )
        if not self.learner.attention and self.curriculum.enabled and len(self.curriculum.stage_agents) > 1:
            _fail(
                f"learner.variant={self.learner.variant!r} has MLP networks that exist only for a fixed N: "
                "set curriculum.enabled=false or use an attention variant (a_maddpg, ra_maddpg)"
            )

    def flat(self) -> dict[str, Any]:
        """Dotted-path -> value, for MLflow params."""
        return _flatten(dataclasses.asdict(self))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# Presets: every field an algorithm implies. A file's or --set's explicit value wins over its preset.
ALGORITHMS: dict[str, dict[str, Any]] = {
    "edpc": {"learner.variant": "ra_maddpg", "evolution.parent_selection": "proportionate",
             "evolution.mutation": True, "curriculum.enabled": True},
    "epc": {"learner.variant": "a_maddpg", "evolution.parent_selection": "top_n",
            "evolution.mutation": False, "curriculum.enabled": True},
    # The baselines train one system per seed (K = 1), as the paper does; set evolution.population_size for more.
    "maddpg": {"learner.variant": "maddpg", "curriculum.enabled": False, "evolution.population_size": 1},
    "r_maddpg": {"learner.variant": "r_maddpg", "curriculum.enabled": False, "evolution.population_size": 1},
    # Table II: RA-MADDPG with EPC's curriculum (no diversity), then + mutation; + both (= edpc).
    "ra_epc": {"learner.variant": "ra_maddpg", "evolution.parent_selection": "top_n",
               "evolution.mutation": False, "curriculum.enabled": True},
    "ra_epc_mutation": {"learner.variant": "ra_maddpg", "evolution.parent_selection": "top_n",
                        "evolution.mutation": True, "curriculum.enabled": True},
}  # fmt: skip


def without_preset(tree: dict[str, Any], keep: typing.Iterable[str] = ()) -> dict[str, Any]:
    """``tree`` without ``algorithm`` and the fields any preset sets, so that another algorithm's preset applies.

    ``keep``: dotted paths the user set explicitly (``explicit_paths``); they stay, as they would in ``train``.
    """
    out = _deep_copy(tree)
    out.pop("algorithm", None)
    for path in {p for preset in ALGORITHMS.values() for p in preset} - set(keep):
        section, key = path.split(".")
        out.get(section, {}).pop(key, None)
    return out


def explicit_paths(path: str | Path | None = None, overrides: list[str] | None = None) -> set[str]:
    """The dotted paths a config file and ``--set`` items set themselves (not filled from defaults or a preset)."""
    tree: dict[str, Any] = {}
    if path is not None:
        tree = _safe_load(Path(path).read_text(encoding="utf-8"), str(path)) or {}
    tree = _deep_copy(tree) if isinstance(tree, dict) else {}
    for key, value in parse_overrides(overrides or []).items():
        _set_dotted(tree, key, value)
    return set(_flatten(tree))


def preset_overrides(config: RunConfig, explicit: typing.Iterable[str]) -> list[str]:
    """The explicit settings of ``config`` that override what its algorithm's preset sets, described."""
    flat, preset = config.flat(), ALGORITHMS[config.algorithm]
    return [
        f"{p}={flat[p]!r} (set explicitly) overrides algorithm={config.algorithm}'s preset {p}={preset[p]!r}"
        for p in sorted(set(explicit) & set(preset))
        if flat[p] != preset[p]
    ]


def _choice(path: str, value: object, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        _fail(f"{path} must be one of {', '.join(allowed)}; got {value!r}")


def _positive(path: str, value: float) -> None:
    if not value > 0:
        _fail(f"{path} must be > 0, got {value!r}")


def _in_range(path: str, value: float, lo: float, hi: float) -> None:
    if not lo <= value <= hi:
        _fail(f"{path} must be in [{lo}, {hi}], got {value!r}")


def _flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = list(value) if isinstance(value, tuple) else value
    return out


class _Loader(yaml.SafeLoader):
    """SafeLoader that reads 1e-3 and 3e4 as floats (YAML 1.1 wants a dot and a signed exponent).

    It refuses explicit tags (``!!python/object``, ``!!binary``, ``!custom``): a config holds plain values only.
    """

    def compose_node(self, parent: yaml.Node | None, index: object) -> yaml.Node | None:
        event = self.peek_event()
        tag = getattr(event, "tag", None)  # None unless the text names a tag (aliases have none)
        if tag is not None:
            shown = tag.replace("tag:yaml.org,2002:", "!!", 1)
            raise yaml.composer.ComposerError(
                problem=f"YAML tag {shown} is not allowed: a config holds plain values", problem_mark=event.start_mark
            )
        return super().compose_node(parent, index)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:\d[\d_]*)?(?:\.\d*)?[eE][-+]?\d+$|^[-+]?\d[\d_]*\.\d*$|^[-+]?\.\d+$|^[-+]?\.(?:inf|Inf)$"),
    list("-+0123456789."),
)
_MERGE_TAG = "tag:yaml.org,2002:merge"


def _check_unique_keys(node: yaml.Node, path: str = "", seen: set[int] | None = None, lines: bool = True) -> None:
    """Refuse a mapping that names a key twice (YAML would let the later one win silently)."""
    seen = set() if seen is None else seen
    if id(node) in seen:  # an alias: already checked
        return
    seen.add(id(node))
    if isinstance(node, yaml.MappingNode):
        first: dict[tuple[str, str], int] = {}
        for key, value in node.value:
            name = key.value if isinstance(key, yaml.ScalarNode) else f"<{key.id}>"
            dotted = f"{path}.{name}" if path else name
            if isinstance(key, yaml.ScalarNode) and key.tag != _MERGE_TAG:
                if (key.tag, name) in first:
                    before = f" (first at line {first[key.tag, name] + 1})" if lines else ""
                    raise yaml.composer.ComposerError(
                        problem=f"duplicate key {dotted}{before}", problem_mark=key.start_mark
                    )
                first[key.tag, name] = key.start_mark.line
            _check_unique_keys(value, dotted, seen, lines)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _check_unique_keys(item, f"{path}[{i}]", seen, lines)


MAX_NODES = 100_000  # a config is small; more after expanding aliases is a mistake (or a "billion laughs")


def _check_aliases(node: yaml.Node, sizes: dict[int, int], open_: set[int]) -> int:
    """Nodes in ``node`` with aliases expanded; refuses an alias inside itself and expansions past MAX_NODES."""
    if id(node) in sizes:
        return sizes[id(node)]
    if id(node) in open_:
        raise yaml.composer.ComposerError(problem="an alias refers to a node that contains it",
                                          problem_mark=node.start_mark)  # fmt: skip
    open_.add(id(node))
    children: list[yaml.Node] = []
    if isinstance(node, yaml.MappingNode):
        children = [n for pair in node.value for n in pair]
    elif isinstance(node, yaml.SequenceNode):
        children = list(node.value)
    size = 1 + sum(_check_aliases(child, sizes, open_) for child in children)
    if size > MAX_NODES:
        raise yaml.composer.ComposerError(
            problem=f"more than {MAX_NODES:,} values once aliases are expanded", problem_mark=node.start_mark
        )
    open_.discard(id(node))
    sizes[id(node)] = size
    return size


def _yaml_message(err: yaml.YAMLError, source: str, lines: bool) -> str:
    """``source, line L, column C: what`` from a PyYAML error (its own text names an anonymous string)."""
    if not isinstance(err, yaml.MarkedYAMLError) or err.problem_mark is None:
        return f"{source}: {err}"
    mark = err.problem_mark
    what = err.problem or "invalid YAML"
    if err.context:
        started = err.context_mark
        where = f" (from line {started.line + 1}, column {started.column + 1})" if lines and started else ""
        what = f"{err.context}{where}: {what}"
    at = f", line {mark.line + 1}, column {mark.column + 1}" if lines else ""
    return f"{source}{at}: {what}"


def _safe_load(text: str, source: str = "<string>", lines: bool = True) -> Any:
    """``yaml.safe_load`` with the float resolver above, no tags and no duplicate keys.

    Raises ConfigError naming ``source`` (a file, or a ``--set`` item) and, with ``lines``, the line and column.
    """
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_aliases(node, {}, set())
        _check_unique_keys(node, lines=lines)
        return loader.construct_document(node)
    except yaml.YAMLError as err:
        raise ConfigError(_yaml_message(err, source, lines)) from None
    finally:
        loader.dispose()


def parse_value(text: str, where: str | None = None) -> Any:
    """A ``--set`` value: YAML scalar or flow list (``3``, ``1e-3``, ``true``, ``[3, 6]``, ``cuda``).

    ``where`` names the value in errors (``--set learner.hidden=[8``); the default is the text itself.
    """
    return _safe_load(text, where or f"value {text!r}", lines=False)


def _set_dotted(tree: dict[str, Any], path: str, value: Any) -> None:
    keys = path.split(".")
    node = tree
    for key in keys[:-1]:
        child = node.setdefault(key, {})
        if not isinstance(child, dict):
            _fail(f"{path}: {key} is not a section")
        node = child
    node[keys[-1]] = value


def _has_dotted(tree: dict[str, Any], path: str) -> bool:
    node: Any = tree
    for key in path.split("."):
        if not isinstance(node, dict) or key not in node:
            return False
        node = node[key]
    return True


def _coerce(path: str, value: Any, hint: Any) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _coerce(path, value, inner)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            _fail(f"{path} must be a list, got {value!r}")
        (inner, _) = typing.get_args(hint)
        return tuple(_coerce(f"{path}[{i}]", v, inner) for i, v in enumerate(value))
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            _fail(f"{path} must be a section (mapping), got {value!r}")
        return _build(hint, value, path)
    if hint is bool:
        if not isinstance(value, bool):
            _fail(f"{path} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, float) and value.is_integer():
            value = int(value)  # 1e5 episodes
        if isinstance(value, bool) or not isinstance(value, int):
            _fail(f"{path} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            _fail(f"{path} must be a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            _fail(f"{path} must be a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config type {hint} at {path}")


def _build(cls: type, values: dict[str, Any], prefix: str = "") -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    odd = [k for k in values if not isinstance(k, str)]
    if odd:
        _fail(f"{prefix or 'the top level'}: keys must be names, got {odd[0]!r}")
    unknown = sorted(set(values) - names)
    if unknown:
        where = prefix or "the top level"
        _fail(
            f"unknown key {prefix + '.' if prefix else ''}{unknown[0]} in {where}; allowed: {', '.join(sorted(names))}"
        )
    kwargs = {k: _coerce(f"{prefix + '.' if prefix else ''}{k}", v, hints[k]) for k, v in values.items()}
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except ValueError as err:  # GameConfig and RewardNoise validate with plain ValueErrors naming the field
        raise ConfigError(str(err)) from err


def config_from_dict(tree: dict[str, Any], overrides: dict[str, Any] | None = None) -> RunConfig:
    """Merge ``overrides`` (dotted paths) into ``tree``, fill the algorithm's preset, build and validate."""
    tree = _deep_copy(tree or {})
    for path, value in (overrides or {}).items():
        _set_dotted(tree, path, value)
    algorithm = tree.get("algorithm", RunConfig.algorithm)
    if not isinstance(algorithm, str) or algorithm not in ALGORITHMS:
        _choice("algorithm", algorithm, tuple(ALGORITHMS))
    for path, value in ALGORITHMS[algorithm].items():
        if not _has_dotted(tree, path):
            _set_dotted(tree, path, value)
    name = tree.get("name", RunConfig.name)
    if isinstance(name, str) and name.strip(".") == "":  # '.' or '..': the experiment folder would escape
        _fail(f"name must not be {name!r}: it names the run folder below storage_path")
    return _build(RunConfig, tree)


def _deep_copy(tree: Any) -> Any:
    if isinstance(tree, dict):
        return {k: _deep_copy(v) for k, v in tree.items()}
    return list(tree) if isinstance(tree, list) else tree


def load_config(path: str | Path | None = None, overrides: list[str] | dict[str, Any] | None = None) -> RunConfig:
    """Read a YAML file (or the defaults when None) and apply ``--set key=value`` overrides."""
    tree: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            _fail(f"config file {path} does not exist")
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as err:
            _fail(f"{path}: not UTF-8 text (byte {err.start + 1}: {err.reason})")
        except OSError as err:
            _fail(f"config file {path} cannot be read: {err.strerror or err}")
        tree = _safe_load(text, str(path)) or {}
        if not isinstance(tree, dict):
            _fail(f"{path} must hold a mapping at the top level")
    if isinstance(overrides, list):
        overrides = parse_overrides(overrides)
    return config_from_dict(tree, overrides)


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``--set key=value`` items -> {dotted path: value}; a later item for the same path wins."""
    parsed: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            _fail(f"--set expects key=value, got {item!r}")
        parsed[key.strip()] = parse_value(text, f"--set {item}")
    return parsed


def _field_comments(cls: type) -> dict[str, str]:
    """The ``# comment`` after each field of a dataclass, read from its source (empty when there is none)."""
    import inspect

    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    pattern = re.compile(r"^\s+(\w+): [^=\n]+=[^#\n]*#\s*(.+)$", re.M)
    return {m.group(1): m.group(2).strip() for m in pattern.finditer(source)}


def describe_fields(cls: type | None = None, prefix: str = "") -> list[str]:
    """One line per config field: dotted path, default and the field's comment (the ``--help`` of train/sweep).

    Presets are not applied: ``algorithm`` fills ``learner.variant``, ``evolution.*`` and ``curriculum.enabled``
    (``ALGORITHMS``) unless the file or ``--set`` gives them."""
    cls = cls or RunConfig
    comments = _field_comments(cls)
    hints = typing.get_type_hints(cls)
    lines: list[str] = []
    for f in dataclasses.fields(cls):
        path = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(hints[f.name]):
            lines.append(f"{path}:")
            lines += describe_fields(hints[f.name], f"{path}.")
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        value = list(default) if isinstance(default, tuple) else default
        text = f"  {path}={json_like(value)}"
        note = comments.get(f.name, "")
        lines.append(f"{text:<44} {note}".rstrip() if note else text)
    return lines


def json_like(value: Any) -> str:
    """A default as it is written after ``--set key=`` (YAML): ``true``, ``[3, 6, 12]``, ``''``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if value == "":
        return "''"
    return str(value)
