"""The population Algorithm 1 drives, behind one small interface, and its in-process implementation. No Ray here.

``Population`` is what ``controller.Controller`` asks of its K individuals, always for all of them at once (in
individual order), so that an implementation may run the K calls in parallel: ``actors.RayPopulation`` sends them
to K Ray actors and waits once; ``LocalPopulation`` runs K ``Member`` objects one after the other in this process
(unit tests, a debugger). A ``Member`` is one ``Individual`` with its checkpoint folder; ``actors.IndividualActor``
is a ``Member`` run as a Ray actor.

Weights cross between members as per-agent dicts of numpy arrays (``NumpyAgent``: what the Ray object store reads
zero-copy); they are copied before use. Stage indices are 0-based here (``stage_<s>.pt``), see ``controller``.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
import torch

from edpc_ray.config import RunConfig
from edpc_ray.individual import AgentWeights, Individual, TrainReport
from edpc_ray.storage import Storage

NumpyAgent = dict[str, np.ndarray]
Origin = tuple[int, int]  # (parent individual, agent index in the parent's set)
LATEST = "latest.pt"
STAGE_CHECKPOINT = re.compile(r"stage_(\d+)(_start)?\.pt")


class Population(Protocol):
    """K individuals, asked together; every list is in individual order (never completion order)."""

    def __len__(self) -> int: ...

    def nodes(self) -> list[tuple[str, int]]:
        """(node id, process id) of each individual."""
        ...

    def start_stage(
        self, stage_index: int, n_agents: int, seeds: list[int], origins: list[list[Origin]] | None
    ) -> None:
        """Each individual k starts stage ``stage_index`` as a new set of ``n_agents`` (seed ``seeds[k]``): fresh
        weights (``origins`` None) or agent ``origins[k][i]`` = (parent, agent) of the previous stage at slot i.
        Every needed agent is read before any individual switches to its new set."""
        ...

    def train_until(self, episodes: int) -> list[TrainReport]:
        """Each individual trains until it has played ``episodes`` episodes of this stage (whole rounds): one
        that restarted from an older checkpoint trains what it lost, a retried call trains nothing twice."""
        ...

    def validate(
        self, episodes: int, rewards: str, seed: int | None = None, policy: str = "learned",
        members: Sequence[int] | None = None,
    ) -> list[np.ndarray]:  # fmt: skip
        """Per-agent mean episode reward, shape (N,), of each individual in ``members`` (default: all)."""
        ...

    def episode_rewards(self, episodes: int, rewards: str, seed: int | None = None) -> list[np.ndarray]:
        """Each agent's reward in each episode, shape (episodes, N), per individual (learned policies)."""
        ...

    def ends_on_food(self, episodes: int, seed: int) -> list[np.ndarray]:
        """Each agent's share of ``episodes`` noise-free games (seed ``seed``) that it ends on a food, its policy
        played by its mode, shape (N,), per individual (``Individual.ends_on_food``: below ``IDLE_ON_FOOD``, idle)."""
        ...

    def weights_finite(self) -> list[bool]: ...

    def all_agent_weights(self, k: int) -> list[NumpyAgent]:
        """Individual k's whole agent set."""
        ...

    def checkpoint(self, name: str) -> None: ...

    def restore(self, name: str) -> None:
        """Every individual loads its checkpoint ``name`` (``--resume``) and makes it its latest."""
        ...


def to_numpy(agent: AgentWeights) -> NumpyAgent:
    return {k: v.numpy() for k, v in agent.items()}


def from_numpy(agent: NumpyAgent) -> AgentWeights:
    return {k: torch.from_numpy(np.array(v, copy=True)) for k, v in agent.items()}


def stage_checkpoints(storage: Storage) -> list[str]:
    """``stage_<s>.pt`` and ``stage_<s>_start.pt`` in ``storage``, newest first (end of s, start of s, end of s-1)."""
    found = {name: m for name in storage.names() if (m := STAGE_CHECKPOINT.fullmatch(name))}
    return sorted(found, key=lambda name: (int(found[name][1]), found[name][2] is None), reverse=True)


def load_latest(storage: Storage) -> dict[str, Any] | None:
    """The checkpoint an individual (re)starts from: ``latest.pt``, else the newest stage checkpoint that loads.

    An unreadable ``latest.pt`` (truncated by a full disk or a copy cut short) must not keep the actor from
    starting while a stage checkpoint is intact: ``--resume`` loads its stage checkpoint next, and a restart
    mid-stage continues from the start of the stage rather than dying. The fallback is printed, naming both files.
    Returns None when there is no ``latest.pt`` (a new individual).
    """
    if not storage.exists(LATEST):
        return None
    try:
        return storage.load_torch(LATEST)
    except Exception as err:  # torch.load: RuntimeError (zip), EOFError, UnpicklingError, ...; a named error later
        problem = f"{storage.uri}/{LATEST} is unreadable ({type(err).__name__}: {err})"
    for name in stage_checkpoints(storage):
        try:
            ckpt = storage.load_torch(name)
        except Exception as err:
            print(f"[edpc] warning: {storage.uri}/{name} is unreadable too ({type(err).__name__})", flush=True)
            continue
        print(f"[edpc] warning: {problem}; restored from {storage.uri}/{name} instead", flush=True)
        return ckpt
    raise RuntimeError(f"{problem}, and no stage checkpoint in {storage.uri} loads either")


class Member:
    """Individual ``index`` of a run and its folder ``<storage_uri>/individual_<index>``; a new one restores
    from its latest checkpoint (a restarted actor continues where it was)."""

    def __init__(self, config: RunConfig, storage_uri: str, index: int) -> None:
        self.config = config
        self.storage = Storage(storage_uri).child(f"individual_{index}")
        self.index = index
        self.individual: Individual | None = None
        if (ckpt := load_latest(self.storage)) is not None:
            self._restore(ckpt)

    def _restore(self, ckpt: dict[str, Any]) -> None:
        self.individual = self._make(ckpt["n_agents"], ckpt["seed"])
        self.individual.restore(ckpt["state"])

    def _make(self, n_agents: int, seed: int) -> Individual:
        c = self.config
        return Individual(c.env.with_agents(n_agents), c.learner, c.individual, seed)

    def node(self) -> tuple[str, int]:
        return "local", os.getpid()

    def start_stage(self, stage_index: int, n_agents: int, seed: int, *agents: NumpyAgent) -> int:
        """A new individual of n_agents for this stage, from shipped agents (the first stage: fresh weights).

        The set as it starts the stage is kept as ``stage_<s>_start.pt``: the lineage can be audited against it.
        """
        self.individual = self._make(n_agents, seed)
        if agents:
            self.individual.load_agents([from_numpy(a) for a in agents])
        self.checkpoint(f"stage_{stage_index}_start.pt")
        self.checkpoint()
        return n_agents

    def train_until(self, episodes: int) -> TrainReport:
        report = self.individual.train_until(episodes)
        self.checkpoint()  # a crash from here on loses at most the next chunk
        return report

    def validate(self, episodes: int, rewards: str, seed: int | None = None, policy: str = "learned") -> np.ndarray:
        return self.individual.validate(episodes, rewards=rewards, policy=policy, seed=seed)

    def episode_rewards(
        self, episodes: int, rewards: str, seed: int | None = None, policy: str = "learned"
    ) -> np.ndarray:
        return self.individual.episode_rewards(episodes, rewards=rewards, policy=policy, seed=seed)

    def ends_on_food(self, episodes: int, seed: int) -> np.ndarray:
        return self.individual.ends_on_food(episodes, "mode", seed)

    def weights_finite(self) -> bool:
        return self.individual.weights_finite()

    def agent_weights(self, k: int) -> NumpyAgent:
        return to_numpy(self.individual.agent_weights(k))

    def all_agent_weights(self) -> list[NumpyAgent]:
        return [self.agent_weights(k) for k in range(self.individual.n_agents)]

    def checkpoint(self, name: str = LATEST) -> str:
        ind = self.individual
        self.storage.save_torch(name, {"n_agents": ind.n_agents, "seed": ind.seed, "state": ind.checkpoint()})
        return f"{self.storage.uri}/{name}"

    def restore(self, name: str) -> int:
        """Load a stage checkpoint (``--resume``) and make it the latest."""
        self._restore(self.storage.load_torch(name))
        self.checkpoint()
        return self.individual.n_agents


class LocalPopulation:
    """K ``Member`` objects in this process, called one after the other (a ``Population``). Unlike an actor it
    leaves ``torch.set_num_threads`` (``individual.torch_threads`` in an actor) to its caller."""

    def __init__(self, config: RunConfig, storage_uri: str) -> None:
        self.members = [Member(config, storage_uri, k) for k in range(config.evolution.population_size)]

    def __len__(self) -> int:
        return len(self.members)

    def nodes(self) -> list[tuple[str, int]]:
        return [m.node() for m in self.members]

    def start_stage(
        self, stage_index: int, n_agents: int, seeds: list[int], origins: list[list[Origin]] | None
    ) -> None:
        if origins is None:
            for m, seed in zip(self.members, seeds, strict=True):
                m.start_stage(stage_index, n_agents, seed)
            return
        needed = {key: self.members[key[0]].agent_weights(key[1]) for key in sorted({o for c in origins for o in c})}
        for m, seed, child in zip(self.members, seeds, origins, strict=True):
            m.start_stage(stage_index, n_agents, seed, *[needed[o] for o in child])

    def train_until(self, episodes: int) -> list[TrainReport]:
        return [m.train_until(episodes) for m in self.members]

    def validate(
        self, episodes: int, rewards: str, seed: int | None = None, policy: str = "learned",
        members: Sequence[int] | None = None,
    ) -> list[np.ndarray]:  # fmt: skip
        which = range(len(self.members)) if members is None else members
        return [self.members[k].validate(episodes, rewards, seed, policy) for k in which]

    def episode_rewards(self, episodes: int, rewards: str, seed: int | None = None) -> list[np.ndarray]:
        return [m.episode_rewards(episodes, rewards, seed) for m in self.members]

    def ends_on_food(self, episodes: int, seed: int) -> list[np.ndarray]:
        return [m.ends_on_food(episodes, seed) for m in self.members]

    def weights_finite(self) -> list[bool]:
        return [m.weights_finite() for m in self.members]

    def all_agent_weights(self, k: int) -> list[NumpyAgent]:
        return self.members[k].all_agent_weights()

    def checkpoint(self, name: str) -> None:
        for m in self.members:
            m.checkpoint(name)

    def restore(self, name: str) -> None:
        for m in self.members:
            m.restore(name)
