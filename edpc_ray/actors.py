"""Thin Ray shells: ``IndividualActor`` wraps an ``Individual``; ``EDPCController`` runs ``controller.Controller``.

Weights cross the object store as per-agent dicts of numpy arrays (zero-copy reads; copied before use), sent
from the parent's actor to the child's actor: the controller only passes object references along.
"""

from __future__ import annotations

import os
import re
from typing import Any

import numpy as np
import ray
import torch

from edpc_ray.config import RunConfig, config_from_dict
from edpc_ray.individual import AgentWeights, Individual, TrainReport
from edpc_ray.process import prepare_process
from edpc_ray.storage import Storage

NumpyAgent = dict[str, np.ndarray]
LATEST = "latest.pt"
STAGE_CHECKPOINT = re.compile(r"stage_(\d+)(_start)?\.pt")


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


@ray.remote(max_restarts=-1, max_task_retries=-1)
class IndividualActor:
    """One individual. After a crash Ray restarts it; ``__init__`` restores from the latest checkpoint."""

    def __init__(self, config: dict[str, Any], storage_uri: str, index: int) -> None:
        self.config: RunConfig = config_from_dict(config)
        torch.set_num_threads(self.config.individual.torch_threads)
        prepare_process(self.config.individual.device)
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
        return ray.get_runtime_context().get_node_id(), os.getpid()

    def start_stage(self, stage: int, n_agents: int, seed: int, *agents: NumpyAgent) -> int:
        """A new individual of n_agents for this stage, from shipped agents (stage 1: fresh weights).

        The set as it starts the stage is kept as ``stage_<s>_start.pt``: the lineage can be audited against it.
        """
        self.individual = self._make(n_agents, seed)
        if agents:
            self.individual.load_agents([from_numpy(a) for a in agents])
        self.checkpoint(f"stage_{stage}_start.pt")
        self.checkpoint()
        return n_agents

    def train(self, episodes: int) -> TrainReport:
        report = self.individual.train(episodes)
        self.checkpoint()  # a crash from here on loses at most the next chunk
        return report

    def validate(self, episodes: int, rewards: str, seed: int | None = None, policy: str = "learned") -> np.ndarray:
        return self.individual.validate(episodes, rewards=rewards, policy=policy, seed=seed)

    def episode_rewards(
        self, episodes: int, rewards: str, seed: int | None = None, policy: str = "learned"
    ) -> np.ndarray:
        return self.individual.episode_rewards(episodes, rewards=rewards, policy=policy, seed=seed)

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


@ray.remote(num_cpus=0, max_restarts=0)
class EDPCController:
    """Runs Algorithm 1; decides, while the individual actors train."""

    def __init__(self, config: dict[str, Any], storage_uri: str, run_id: str | None, tracking_uri: str) -> None:
        from edpc_ray.controller import Controller

        self.controller = Controller(config_from_dict(config), storage_uri, run_id, tracking_uri)

    def run(self, resume: bool = False) -> dict[str, Any]:
        return self.controller.run(resume=resume)
