"""The schema: pydantic models with defaults, field docs and cross-field checks; the algorithm presets.

Every model is strict (no string -> number, no 1 -> true), forbids unknown keys and is frozen. Two exceptions to
strictness, both lossless: an integral float is an integer (``stage_episodes: [1e5, 5e4]``) and a list is a
tuple (YAML has no tuples). ``ValidationError`` never leaves this package: ``config_error`` turns it into a
``ConfigError`` that names each field's dotted path and what it allows.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import typing
from typing import Annotated, Any, ClassVar, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    GetCoreSchemaHandler,
    ValidationError,
    ValidationInfo,
    create_model,
    field_validator,
    model_validator,
)
from pydantic_core import core_schema

from edpc_ray.config.errors import config_error
from edpc_ray.envs.food_collection import GameConfig


def _whole_number(value: Any) -> Any:
    """1e5 (a float in YAML) -> 100000; anything else is left to the strict int check."""
    return int(value) if isinstance(value, float) and value.is_integer() else value


def _as_tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


Int = Annotated[int, BeforeValidator(_whole_number)]
Ints = Annotated[tuple[Int, ...], BeforeValidator(_as_tuple)]
STRICT = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)

Variant = Literal["maddpg", "r_maddpg", "a_maddpg", "ra_maddpg"]
Dtype = Literal["auto", "float32", "bfloat16"]
NatureReward = Literal["online", "target"]
ActorGradient = Literal["gumbel", "expected", "greedy"]
Bootstrap = Literal["policy", "greedy", "double"]
ActorValues = Literal["after_critic_step", "before_critic_step"]
ParentSelection = Literal["proportionate", "top_n"]
SelectionForm = Literal["monotone", "paper"]
Pairing = Literal["with_replacement", "distinct"]
ValidationRewards = Literal["noisy", "true"]
VARIANTS: tuple[str, ...] = typing.get_args(Variant)
DTYPES: tuple[str, ...] = typing.get_args(Dtype)[1:]
NATURE_REWARDS: tuple[str, ...] = typing.get_args(NatureReward)
PARENT_SELECTIONS: tuple[str, ...] = typing.get_args(ParentSelection)
SELECTION_FORMS: tuple[str, ...] = typing.get_args(SelectionForm)
PAIRINGS: tuple[str, ...] = typing.get_args(Pairing)
VALIDATION_REWARDS: tuple[str, ...] = typing.get_args(ValidationRewards)


class _Section(BaseModel):
    """A strict, frozen section; building one directly raises ConfigError too (never ValidationError)."""

    model_config = STRICT
    SECTION: ClassVar[str] = ""  # its dotted path in RunConfig

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as err:
            raise config_error(err, SECTIONS, self.SECTION) from None

    __init__.__pydantic_base_init__ = True  # type: ignore[attr-defined]  # validation of a tree need not call it


class LearnerConfig(_Section):
    """RA-MADDPG and its variants (paper section III). The paper gives no learner hyperparameters; the defaults are the
    public MADDPG/EPC/R-MADDPG code's except where ``python -m edpc_ray.bench learn`` and EDPC runs measured better
    (README, "Learning"; every run in ``results/learn/README.md``): hidden 32 and batch 256 (not 64 and 1024: the same
    scores at a quarter of the cost), lr actor 3e-3 and nature 1e-2, a 2,048-transition warm-up, since 2026-12-19 the
    greedy setting: ``food_relations`` with an entity embedding in the policy alone (``entity_embed=16``,
    ``entity_embed_critic=false``), gamma 0.9, a best-response critic target (``bootstrap="greedy"``) and the greedy
    actor (``actor_gradient="greedy"``), and since 2026-12-22 epsilon-greedy exploration (``exploration_epsilon=0.1``)
    and the idle-agent repair (``idle_repair_every=1000``).
    Over six seeds at N = 3, sigma = 3 the greedy setting scores 0.68 of the way from random to scripted against the
    MADDPG-style update's 0.59, 0.74 with the exploration, ahead on five seeds and level on one (at N = 6 ahead on
    both seeds run), and 0.81 with the repair too (N = 6: 0.74 over four seeds; sigma = 0: 0.83 at N = 3, 0.78 at
    N = 6); an EDPC run on the greedy setting reached 0.72 at N = 6 against 0.62. It takes off later (~3,000
    updates to half way, against ~2,200). ``bootstrap="policy"`` with ``actor_gradient="gumbel"`` (and ``gamma=0.95``,
    no relations or embedding, ``exploration_epsilon=0``, ``idle_repair_every=0``) is MADDPG's own update.
    ``entropy_bonus``, ``entropy_target``, ``actor_warmup``, ``actor_delay``, ``actor_gradient="expected"`` and
    ``n_step`` are measured options that did not lift the mean over seeds. Without the repair some seeds end with one
    agent that never learns ("What a stalled seed does" in ``results/learn/README.md``); copying the set's best agent
    over it, EDPC's reward-guided mutation inside one set, lifts those seeds to the others' level."""

    SECTION: ClassVar[str] = "learner"
    variant: Variant = Field(
        "ra_maddpg", description="maddpg | r_maddpg (MLP nets) | a_maddpg (EPC) | ra_maddpg (attention)"
    )
    hidden: Int = Field(32, gt=0, description="width of every hidden layer and embedding")
    lr_actor: float = Field(3e-3, gt=0)
    lr_critic: float = Field(1e-2, gt=0)
    lr_nature: float = Field(1e-2, gt=0)
    gamma: float = Field(0.9, ge=0, le=1)
    tau: float = Field(0.01, ge=0, le=1, description="Polyak rate of the target networks")
    batch_size: Int = Field(256, gt=0)
    update_every: Int = Field(
        100, gt=0, description="one update of all agents per this many collected transitions (joint steps)"
    )
    warmup_transitions: Int = Field(2048, ge=0, description="transitions in the replay before the first update")
    grad_clip: float = Field(0.5, gt=0, description="per-agent gradient-norm clip")
    logit_penalty: float = Field(1e-3, ge=0, description="actor regulariser on the policy's logits")
    entropy_bonus: float = Field(
        0.0, ge=0, description="beta: the actor ascends Q + beta * entropy of its softmax (0: MADDPG's actor loss)"
    )
    entropy_target: float = Field(
        0.0, ge=0, le=1.6,
        description="nats; > 0: each agent's beta adapts (starting at entropy_bonus) to hold its policy's mean "
        "entropy near this (SAC's temperature); 0: beta stays entropy_bonus",
    )  # fmt: skip
    entropy_rate: float = Field(
        0.01, gt=0, description="entropy_target: log beta moves by this x (target - entropy) per policy step"
    )
    actor_warmup: Int = Field(
        0, ge=0, description="updates of a stage that train the critic and nature actor only (the policy waits)"
    )
    actor_delay: Int = Field(
        1, gt=0, description="the policy steps once per this many updates (TD3's delayed policy update; 1: every)"
    )
    n_step: Int = Field(
        1, gt=0,
        description="critic targets from n-step returns: the rewards of the next n - 1 steps of the same game "
        "(the nature actor's for r_maddpg/ra_maddpg), then gamma^n Q'; shorter at an episode's end (1: MADDPG)",
    )  # fmt: skip
    actor_gradient: ActorGradient = Field(
        "greedy",
        description="gumbel: ascend Q at a Gumbel-softmax sample of the own action (MADDPG) | expected: ascend "
        "sum_a pi(a|o) Q(.., e_a, ..), the exact expectation over the 5 one-hot own actions (no sampling noise) | "
        "greedy: descend the cross-entropy -log pi(a*|o) to the one-hot action a* of the highest Q(.., e_a, ..) "
        "(greedy policy improvement; its gradient does not vanish when the softmax saturates)",
    )
    actor_values: ActorValues = Field(
        "after_critic_step",
        description="which critic the greedy / expected actor compares the 5 own actions with: after_critic_step: "
        "the critic after this update's critic step (one more forward pass) | before_critic_step: the critic as the "
        "critic loss saw it, from that loss's own forward pass, which then encodes every agent's token once for "
        "both (1.04-1.17x the update rate at N = 12; measured to learn worse at N = 3, sigma = 3: final -0.03 +- "
        "0.02 over four seeds, one below target: README, The learner). actor_gradient=gumbel differentiates "
        "through the critic after its step either way",
    )
    bootstrap: Bootstrap = Field(
        "greedy",
        description="the own next action in the critic target: policy: pi'_i(o'_i), Q of following the policy "
        "(MADDPG) | greedy: the best of the 5 one-hot actions under Q'_i (a best response to the others' pi', "
        "Q-learning's max) | double: that action picked by the online Q_i, valued by Q'_i (double Q-learning)",
    )
    nature_lambda: float = Field(1.0, ge=0, description="lambda of the nature loss MSE(r^, r~) + lambda * mean(r^)")
    nature_reward: NatureReward = Field(
        "online", description="which Nat gives the critic target's reward (eq. 11): online | target (Nat')"
    )
    lr_decay_start: Int = Field(
        0, ge=0, description="updates of a stage after which every learning rate decays linearly (see lr_decay_updates)"
    )
    lr_decay_updates: Int = Field(
        0, ge=0, description="length of that linear decay in updates (0: constant learning rates)"
    )
    lr_final: float = Field(0.1, gt=0, le=1, description="what the decay multiplies each learning rate by at its end")
    exploration_hold: Int = Field(
        1, gt=0, description="training games hold each agent's Gumbel noise for this many steps (1: fresh each step)"
    )
    exploration_epsilon: float = Field(
        0.1, ge=0, le=1,
        description="training games: each agent's action is, with this probability per step, a uniform one-hot "
        "action instead of its policy's sample (0: MADDPG's Gumbel exploration alone; 0.1 since 2026-12-22)",
    )  # fmt: skip
    idle_repair_every: Int = Field(
        1000, ge=0,
        description="every this many updates of a stage, each idle agent (ending < 10 % of 256 noise-free games "
        "on a food, played by the mode) becomes a copy of the agent ending on one most often, if that one does in "
        ">= half of them: reward-guided mutation inside one set (0: never; 1000 since 2026-12-22). Attention "
        "variants only (a_maddpg, ra_maddpg): an MLP agent's networks read the agents in index order",
    )  # fmt: skip
    replay_capacity: Int = Field(
        2_500_000, gt=0,
        description="transitions (joint steps of one game; one update per 100): 2.5M holds a whole stage of "
        "configs/paper.yaml (1e5 episodes x 25 steps at N = 3) and never evicts; 1M, the default until "
        "2026-12-24, evicts after 10^4 updates, which lowered every paired run's final (README, Learning). "
        "Start-up checks that the full capacity fits the free memory (0.46 / 0.9 / 1.8 GiB per individual at "
        "N = 3 / 6 / 12); a CPU replay's pages are backed only as it fills",
    )  # fmt: skip
    dtype: Dtype = Field(
        "auto",
        description="auto (bf16 on CUDA with compute capability >= 8, fp32 on every CPU: README, Learning, 'bf16 "
        "and learning'; the run's MLflow tag learner_dtype says which ran) | float32 | bfloat16 (on a CPU fast only "
        "with avx512_bf16 or AMX: elsewhere emulated, ~100x slower than fp32)",
    )
    food_relations: bool = Field(
        True, description="attention: each food also carries the nearest other agent's distance to it"
    )
    entity_embed: Int = Field(
        16, ge=0, description="attention: width of the per-entity embedding keys/values come from (0: linear keys)"
    )
    entity_embed_critic: bool = Field(
        False,
        description="attention: the critic and nature actor embed entities too (false: only the policy; the "
        "critic's O x M x N tokens make its embedding the costly one)",
    )

    @model_validator(mode="after")
    def _entropy(self) -> LearnerConfig:
        if self.entropy_target > 0 and self.entropy_bonus <= 0:
            raise ValueError(
                f"learner.entropy_target={self.entropy_target:g} adapts beta from learner.entropy_bonus, which must "
                "then be > 0 (e.g. 0.03)"
            )
        return self

    @property
    def attention(self) -> bool:
        return self.variant in ("a_maddpg", "ra_maddpg")

    @property
    def nature(self) -> bool:
        return self.variant in ("r_maddpg", "ra_maddpg")


# The LearnerConfig fields that restore MADDPG's own update and exploration (the defaults before 2026-12-19 and
# 2026-12-22): a policy-gradient actor through a Gumbel sample, the critic's target under the target policy, no
# entity relations or embedding, Gumbel noise alone, no agent copied within a set.
# ``LearnerConfig(**{**MADDPG_UPDATE, ...})``.
MADDPG_UPDATE: dict[str, Any] = {
    "actor_gradient": "gumbel", "bootstrap": "policy", "gamma": 0.95, "food_relations": False, "entity_embed": 0,
    "exploration_epsilon": 0.0, "idle_repair_every": 0,
}  # fmt: skip


class IndividualConfig(_Section):
    """How one individual (an agent set and its games) runs."""

    SECTION: ClassVar[str] = "individual"
    n_envs: Int = Field(32, gt=0, description="B parallel games")
    device: str = Field("cpu", description="cpu | cuda | cuda:N")
    torch_threads: Int = Field(1, gt=0, description="torch.set_num_threads in each individual actor")
    num_cpus: float = Field(
        0.0, ge=0, description="Ray CPU share of each individual actor; 0 = auto: min(1, cluster CPUs / K)"
    )

    @field_validator("device")
    @classmethod
    def _device(cls, device: str) -> str:
        if not re.fullmatch(r"cpu|cuda(:\d+)?", device):
            raise ValueError(f"individual.device must be 'cpu', 'cuda' or 'cuda:N', got {device!r}")
        return device


class EvolutionConfig(_Section):
    """How stage s+1's population is bred from stage s (Algorithm 1 lines 4-14, Algorithm 2)."""

    SECTION: ClassVar[str] = "evolution"
    population_size: Int = Field(3, gt=0, description="K")
    parent_selection: ParentSelection = Field("proportionate", description="proportionate (eq. 16) | top_n (EPC)")
    selection_alpha: float = Field(3.0, ge=0, description="alpha of eq. 16")
    selection_form: SelectionForm = Field(
        "monotone", description="monotone: x = r_A | paper: x = |r_A| (see evolution.py)"
    )
    top_n: Int = Field(2, gt=0, description="EPC's number of parents")
    pairing: Pairing = Field(
        "with_replacement", description="top_n's pairs: with_replacement (a set may pair with itself) | distinct"
    )
    mutation: bool = Field(True, description="reward-guided mutation (Algorithm 2)")
    mutation_prob: float = Field(0.25, ge=0, le=1, description="mu")
    validation_episodes: Int = Field(25, gt=0, description="T_m")
    validation_rewards: ValidationRewards = Field(
        "noisy", description="what validation sees: noisy (deployment) | true"
    )
    test_episodes: Int = Field(10_000, gt=0, description="T_o, in the noise-free game")

    @model_validator(mode="after")
    def _pairs(self) -> EvolutionConfig:
        if self.pairing == "distinct" and self.top_n < 2:
            raise ValueError(f"evolution.pairing=distinct needs evolution.top_n >= 2, got {self.top_n}")
        return self


class CurriculumConfig(_Section):
    """The stages: game sizes and training episodes per stage (the paper: 3 -> 6 -> 12; 1e5, 5e4, 5e4)."""

    SECTION: ClassVar[str] = "curriculum"
    enabled: bool = Field(
        True, description="False: train the last stage's N directly for the sum of all episodes (MADDPG baselines)"
    )
    stage_agents: Ints = (3, 6, 12)
    stage_episodes: Ints = (100_000, 50_000, 50_000)

    @model_validator(mode="after")
    def _stages(self) -> CurriculumConfig:
        agents, episodes = self.stage_agents, self.stage_episodes
        if not agents:
            raise ValueError("curriculum.stage_agents must list at least one stage")
        if len(agents) != len(episodes):
            raise ValueError(
                f"curriculum.stage_episodes must have one entry per stage ({len(agents)}), got {len(episodes)}"
            )
        for s, (n, e) in enumerate(zip(agents, episodes, strict=True)):
            if n < 1 or e < 1:
                raise ValueError(f"curriculum stage {s}: agents and episodes must be >= 1, got {n} and {e}")
            if s and n != 2 * agents[s - 1]:
                raise ValueError(f"curriculum.stage_agents must double each stage (P1' u P2'), got {list(agents)}")
        return self

    @property
    def stages(self) -> tuple[tuple[int, int], ...]:
        """(agents, episodes) per stage actually trained."""
        if self.enabled:
            return tuple(zip(self.stage_agents, self.stage_episodes, strict=True))
        return ((self.stage_agents[-1], sum(self.stage_episodes)),)


def _field_comments(cls: type) -> dict[str, str]:
    """The ``# comment`` after each field of a dataclass, read from its source (empty when there is none)."""
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    pattern = re.compile(r"^\s+(\w+): [^=\n]+=[^#\n]*#\s*(.+)$", re.M)
    return {m.group(1): m.group(2).strip() for m in pattern.finditer(source)}


def _env_model() -> type[BaseModel]:
    """GameConfig's fields as a strict model (the ``env`` section's keys, types, defaults and comments)."""
    hints, notes = typing.get_type_hints(GameConfig), _field_comments(GameConfig)
    ours = {int: Int, int | None: Int | None}
    fields = {
        f.name: (ours.get(hints[f.name], hints[f.name]), Field(f.default, description=notes.get(f.name)))
        for f in dataclasses.fields(GameConfig)
    }
    return create_model("EnvConfig", __config__=STRICT, **fields)  # type: ignore[call-overload]


EnvConfig = _env_model()


class _GameSection:
    """``env``: validated as EnvConfig, held as the game's own frozen GameConfig (whose checks then run)."""

    @classmethod
    def __get_pydantic_core_schema__(cls, source: Any, handler: GetCoreSchemaHandler) -> core_schema.CoreSchema:
        def build(value: Any, validate: core_schema.ValidatorFunctionWrapHandler) -> GameConfig:
            if isinstance(value, GameConfig):
                return value
            return GameConfig(**dict(validate(value)))

        return core_schema.no_info_wrap_validator_function(
            build,
            handler.generate_schema(EnvConfig),
            serialization=core_schema.plain_serializer_function_ser_schema(dataclasses.asdict),
        )


class RunConfig(_Section):
    """A whole EDPC (or baseline) run."""

    name: str = Field("edpc", description="MLflow experiment name")
    algorithm: str = Field(
        "edpc", description="edpc | epc | maddpg | r_maddpg | ra_epc | ra_epc_mutation (presets: ALGORITHMS)"
    )
    seed: Int = 0
    tracking_uri: str = Field("", description='"" = MLFLOW_TRACKING_URI or sqlite:///<cwd>/mlflow.db')
    storage_path: str = Field("edpc_runs", description="checkpoints: a local path or a pyarrow filesystem URI")
    results_dir: str = Field(
        "", description='"" = off; else each finished run writes <results_dir>/<name>/<record>.json (results.py)'
    )
    progress_every_s: float = Field(10.0, description="seconds between progress lines")
    env: Annotated[GameConfig, _GameSection] = Field(default_factory=GameConfig)
    learner: LearnerConfig = Field(default_factory=LearnerConfig)
    individual: IndividualConfig = Field(default_factory=IndividualConfig)
    evolution: EvolutionConfig = Field(default_factory=EvolutionConfig)
    curriculum: CurriculumConfig = Field(default_factory=CurriculumConfig)

    @field_validator("algorithm")
    @classmethod
    def _algorithm(cls, algorithm: str) -> str:
        if algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm must be one of {', '.join(ALGORITHMS)}; got {algorithm!r}")
        return algorithm

    @field_validator("name")
    @classmethod
    def _name(cls, name: str) -> str:
        if name.strip(".") == "":  # '.' or '..': the experiment folder would escape
            raise ValueError(f"name must not be {name!r}: it names the run folder below storage_path")
        if not re.fullmatch(r"[A-Za-z0-9_.\-]+", name):
            raise ValueError(f"name must be letters, digits, '_', '-' or '.', got {name!r}")
        return name

    @model_validator(mode="after")
    def _across_sections(self, info: ValidationInfo) -> RunConfig:
        if (info.context or {}).get("fields_only"):  # config_from_dict: values first, then preset conflicts
            return self
        ev = self.evolution
        if ev.parent_selection == "top_n" and ev.top_n > ev.population_size:
            raise ValueError(
                f"evolution.top_n ({ev.top_n}) must be <= evolution.population_size ({ev.population_size})"
            )
        lr, b = self.learner, self.individual.n_envs
        if lr.warmup_transitions > lr.replay_capacity:
            raise ValueError(
                f"learner.warmup_transitions ({lr.warmup_transitions}) must be <= learner.replay_capacity "
                f"({lr.replay_capacity}): the replay would never hold enough transitions for a first update"
            )
        if lr.replay_capacity < b:
            raise ValueError(
                f"learner.replay_capacity ({lr.replay_capacity}) must be >= individual.n_envs ({b}): one step of "
                "the B games stores B transitions"
            )
        if not self.learner.attention and self.curriculum.enabled and len(self.curriculum.stage_agents) > 1:
            raise ValueError(
                f"learner.variant={self.learner.variant!r} has MLP networks that exist only for a fixed N: "
                "set curriculum.enabled=false or use an attention variant (a_maddpg, ra_maddpg)"
            )
        return self

    def to_dict(self) -> dict[str, Any]:
        """The nested tree (tuples stay tuples), as results records and ``config.json`` hold it."""
        return self.model_dump()

    def flat(self) -> dict[str, Any]:
        """Dotted-path -> value (lists for tuples), for MLflow params."""
        return flatten(self.to_dict())


# Presets: what each algorithm is. A file or --set may restate a preset's value, not contradict it (load_config).
ALGORITHMS: dict[str, dict[str, Any]] = {
    "edpc": {"learner.variant": "ra_maddpg", "evolution.parent_selection": "proportionate",
             "evolution.mutation": True, "curriculum.enabled": True},
    "epc": {"learner.variant": "a_maddpg", "evolution.parent_selection": "top_n",
            "evolution.mutation": False, "curriculum.enabled": True},
    "maddpg": {"learner.variant": "maddpg", "curriculum.enabled": False},
    "r_maddpg": {"learner.variant": "r_maddpg", "curriculum.enabled": False},
    # Table II: RA-MADDPG with EPC's curriculum (no diversity), then + mutation; + both (= edpc).
    "ra_epc": {"learner.variant": "ra_maddpg", "evolution.parent_selection": "top_n",
               "evolution.mutation": False, "curriculum.enabled": True},
    "ra_epc_mutation": {"learner.variant": "ra_maddpg", "evolution.parent_selection": "top_n",
                        "evolution.mutation": True, "curriculum.enabled": True},
}  # fmt: skip
# Defaults an algorithm brings that a file or --set may change (a budget, not what the algorithm is): the
# baselines train one system per seed (K = 1), as the paper does; evolution.population_size=3 gives them three.
ALGORITHM_DEFAULTS: dict[str, dict[str, Any]] = {
    "maddpg": {"evolution.population_size": 1},
    "r_maddpg": {"evolution.population_size": 1},
}
SECTIONS: dict[str, type[BaseModel]] = {
    "": RunConfig, "env": EnvConfig, "learner": LearnerConfig, "individual": IndividualConfig,
    "evolution": EvolutionConfig, "curriculum": CurriculumConfig,
}  # fmt: skip


def flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} -> {"a.b": 1}; tuples become lists (as JSON and MLflow show them)."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = list(value) if isinstance(value, tuple) else value
    return out


def describe_fields(cls: type[BaseModel] | None = None, prefix: str = "") -> list[str]:
    """One line per config field: dotted path, default and the field's doc (the ``--help`` of train/sweep).

    Presets are not applied: ``algorithm`` sets ``learner.variant``, ``evolution.*`` and ``curriculum.enabled``
    (``ALGORITHMS``)."""
    cls = cls or RunConfig
    lines: list[str] = []
    for name, info in cls.model_fields.items():
        path = f"{prefix}{name}"
        section = SECTIONS.get(path)
        if section is not None:
            lines.append(f"{path}:")
            lines += describe_fields(section, f"{path}.")
            continue
        default = info.get_default(call_default_factory=True)
        text = f"  {path}={json_like(list(default) if isinstance(default, tuple) else default)}"
        lines.append(f"{text:<44} {info.description}" if info.description else text)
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
