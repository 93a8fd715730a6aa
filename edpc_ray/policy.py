"""Trained agents for use: load a saved agent set, fit it to any N, and act on food_collection_v0's observations.

A saved set is the safetensors file a run logs (``model/best_agents.safetensors``): keys
``agent<i>/<network>/<param>``, one agent dict per ``i`` as ``Individual.agent_weights`` gives it. The file alone
says which networks the agents have (attention or MLP, with or without a nature actor, the hidden width, the food
relations and entity embeddings: ``architecture_of``).

Zero-shot scale-up: attention networks have no weight that depends on N or L (population invariance), so a set of
K agents plays a game of any N. The set is *tiled*: game agent i is played by set agent i mod K (a 3-agent set in
a 6-agent game: set agents 0, 1, 2, 0, 1, 2). MLP agents (maddpg, r_maddpg) read a flat observation whose size
fixes N and L: they play only their own game size.

    from edpc_ray.envs import food_collection_v0
    from edpc_ray.policy import AgentSetPolicy

    env = food_collection_v0.parallel_env(n_agents=6)
    policy = AgentSetPolicy.for_env("best_agents.safetensors", env)
    obs, _ = env.reset(seed=0)
    while env.agents:
        obs, rewards, terminations, truncations, infos = env.step(policy(obs))
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from edpc_ray.envs.food_collection import flat_obs_dim, unflatten_obs
from edpc_ray.nets import DEFAULT_HEADS, FOOD_FEATURES, FOOD_RELATION_FEATURES, build_networks, gumbel_softmax

AgentWeights = dict[str, Tensor]  # as edpc_ray.individual.AgentWeights: "role/param" -> tensor
_KEY = re.compile(r"agent(\d+)/(.+)")


def save_agent_set(path: str | Path, agents: list[AgentWeights]) -> Path:
    """Write ``agents`` as a run logs them: keys ``agent<i>/<network>/<param>``, metadata ``n_agents``."""
    from safetensors.torch import save_file

    tensors = {f"agent{i}/{k}": v.detach().cpu().contiguous() for i, a in enumerate(agents) for k, v in a.items()}
    save_file(tensors, str(path), metadata={"n_agents": str(len(agents))})
    return Path(path)


def load_agent_set(path: str | Path) -> list[AgentWeights]:
    """The agent dicts of a saved set (``agent<i>/...`` keys), in agent order, as CPU float32 tensors."""
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no agent set at {path}")
    agents: dict[int, AgentWeights] = {}
    for key, value in load_file(str(path)).items():
        match = _KEY.fullmatch(key)
        if match is None:
            raise ValueError(f"{path}: key {key!r} is not agent<i>/<network>/<param>")
        agents.setdefault(int(match[1]), {})[match[2]] = value.float()
    if sorted(agents) != list(range(len(agents))) or not agents:
        raise ValueError(f"{path}: agents {sorted(agents)} are not agent0..agent<K-1>")
    return [agents[i] for i in range(len(agents))]


def network_of(agents: list[AgentWeights]) -> tuple[str, int]:
    """(learner variant, hidden width) of a saved set, read from its keys and shapes."""
    keys = agents[0]
    if "policy/head.weight" in keys:
        attention, hidden = True, keys["policy/head.weight"].shape[0]
    elif "policy/l3.weight" in keys:
        attention, hidden = False, keys["policy/l3.weight"].shape[0]
    else:
        raise ValueError(f"not an agent set of this project: no policy head among keys {sorted(keys)[:5]}...")
    nature = any(k.startswith("nature/") for k in keys)
    variant = {(True, True): "ra_maddpg", (True, False): "a_maddpg", (False, True): "r_maddpg"}.get(
        (attention, nature), "maddpg"
    )
    return variant, int(hidden)


def architecture_of(agents: list[AgentWeights]) -> dict[str, Any]:
    """The ``learner`` fields that shape a saved set's networks, read from its keys and shapes: variant, hidden,
    food_relations, entity_embed and entity_embed_critic (a ``LearnerConfig`` built with them loads the set)."""
    variant, hidden = network_of(agents)
    fields: dict[str, Any] = {"variant": variant, "hidden": hidden}
    if variant in ("maddpg", "r_maddpg"):
        return fields
    keys = agents[0]
    embed = keys.get("policy/encoder.food_attention.embed.weight")
    if embed is not None:  # [food features, embed width]
        food_features = embed.shape[0]
    else:  # keys are the raw features: the query maps to heads x features
        food_features = keys["policy/encoder.food_attention.query.weight"].shape[1] // DEFAULT_HEADS
    if food_features not in (FOOD_FEATURES, FOOD_RELATION_FEATURES):
        raise ValueError(
            f"not an agent set of this project: {food_features} food features (expected {FOOD_FEATURES}, or "
            f"{FOOD_RELATION_FEATURES} with food_relations)"
        )
    fields["food_relations"] = food_features == FOOD_RELATION_FEATURES
    fields["entity_embed"] = 0 if embed is None else int(embed.shape[1])
    critic_keys = any(k.startswith("critic/") for k in keys)  # a set may hold its policies alone
    fields["entity_embed_critic"] = (  # True (the default) where it shapes nothing
        embed is None or not critic_keys or "critic/encoder.food_attention.embed.weight" in keys
    )
    return fields


def assignment(set_size: int, n_agents: int) -> list[int]:
    """Which set agent plays each of the game's n_agents agents: tiled, game agent i -> set agent i mod K."""
    if set_size < 1 or n_agents < 1:
        raise ValueError(f"need a set of >= 1 agents and a game of >= 1 agents, got {set_size} and {n_agents}")
    return [i % set_size for i in range(n_agents)]


def fit_to_game(agents: list[AgentWeights], n_agents: int, n_foods: int | None = None) -> list[AgentWeights]:
    """The set tiled to a game of ``n_agents`` (see ``assignment``); refuses MLP sets of another game size."""
    variant, _ = network_of(agents)
    if variant in ("maddpg", "r_maddpg"):
        obs_dim = agents[0]["policy/l1.weight"].shape[0]
        foods = n_agents if n_foods is None else n_foods
        if obs_dim != flat_obs_dim(n_agents, foods):
            raise ValueError(
                f"a {variant} set has MLP networks for one game size (observations of {obs_dim} features), not "
                f"N={n_agents}, L={foods} ({flat_obs_dim(n_agents, foods)}): zero-shot scale-up needs an "
                "attention variant (a_maddpg, ra_maddpg)"
            )
    return [agents[k] for k in assignment(len(agents), n_agents)]


class AgentSetPolicy:
    """A saved agent set as a callable for food_collection_v0: observation dict -> action dict.

    Each agent acts on its own observation only (pi_i(o_i)); actions are a Gumbel-softmax sample of its policy,
    as in training and validation (``deterministic=True``: the softmax of the logits). ``action_type="discrete"``
    returns the index of the largest action component.
    """

    def __init__(
        self,
        agents: list[AgentWeights] | str | Path,
        n_agents: int,
        n_foods: int | None = None,
        *,
        agent_names: list[str] | None = None,
        action_type: str = "continuous",
        deterministic: bool = False,
        seed: int = 0,
    ) -> None:
        if isinstance(agents, str | Path):
            agents = load_agent_set(agents)
        if action_type not in ("continuous", "discrete"):
            raise ValueError(f"action_type must be 'continuous' or 'discrete', got {action_type!r}")
        self.set_size, self.n_agents = len(agents), n_agents
        self.n_foods = n_agents if n_foods is None else n_foods
        shape = architecture_of(agents)
        self.variant = shape["variant"]
        players = fit_to_game(agents, n_agents, n_foods)
        self.network = build_networks(
            self.variant in ("a_maddpg", "ra_maddpg"), n_agents, n_agents, self.n_foods, shape["hidden"],
            food_relations=shape.get("food_relations", False), entity_embed=shape.get("entity_embed", 0),
            generator=torch.Generator(),
        )[0]  # fmt: skip
        with torch.no_grad():  # every initial weight is replaced by the players'
            for name, p in self.network.named_parameters():
                p.copy_(torch.stack([a[f"policy/{name}"] for a in players]))
        self.network.requires_grad_(False)
        names = agent_names if agent_names is not None else [f"agent_{i}" for i in range(n_agents)]
        if len(names) != n_agents:
            raise ValueError(f"agent_names has {len(names)} names for a game of {n_agents} agents")
        self.index = {name: i for i, name in enumerate(names)}
        self.action_type, self.deterministic = action_type, deterministic
        self.generator = torch.Generator().manual_seed(seed)
        self._owners = torch.arange(n_agents)

    @classmethod
    def for_env(cls, agents: list[AgentWeights] | str | Path, env: Any, **kwargs: Any) -> AgentSetPolicy:
        """The policy for a food_collection_v0 env (parallel or AEC): its N, L, agent names and action type."""
        game = env.unwrapped
        return cls(agents, game.config.n_agents, game.config.foods, agent_names=list(game.possible_agents),
                   action_type=game.action_type, **kwargs)  # fmt: skip

    def actions(self, flat_obs: Tensor) -> Tensor:
        """Actions [B, N, 5] for observation rows [B, N, obs_dim]."""
        logits = self.network(unflatten_obs(flat_obs, self.n_foods), self._owners)  # [N, B, 5]
        probs = torch.softmax(logits, -1) if self.deterministic else gumbel_softmax(logits, self.generator)
        return probs.transpose(0, 1)

    @torch.no_grad()
    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, Any]:
        """One action per agent in ``observations`` (live agents of a parallel env)."""
        unknown = sorted(set(observations) - set(self.index))
        if unknown:
            raise KeyError(f"observations of unknown agents {unknown}; this policy plays {list(self.index)}")
        rows = torch.zeros(1, self.n_agents, flat_obs_dim(self.n_agents, self.n_foods))
        for name, obs in observations.items():  # an absent agent's row stays zero: pi_i reads only o_i
            rows[0, self.index[name]] = torch.as_tensor(np.asarray(obs, np.float32))
        actions = self.actions(rows)[0]
        if self.action_type == "discrete":
            return {name: int(actions[self.index[name]].argmax()) for name in observations}
        return {name: actions[self.index[name]].numpy().astype(np.float32) for name in observations}
