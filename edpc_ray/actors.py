"""Thin Ray shells: ``IndividualActor`` is a ``population.Member`` as an actor, ``RayPopulation`` drives K of
them as one ``population.Population``, ``EDPCController`` runs ``controller.Controller`` over them.

Every ``RayPopulation`` call sends its K remote calls first and then waits once, so the individuals train,
validate and test in parallel. Weights cross the object store as per-agent dicts of numpy arrays (zero-copy
reads; copied before use), sent from the parent's actor to the child's actor: the controller passes references.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import ray
import torch

from edpc_ray.config import RunConfig, config_from_dict
from edpc_ray.controller import Controller, RunSummary
from edpc_ray.individual import TrainReport
from edpc_ray.population import Member, NumpyAgent, Origin
from edpc_ray.process import prepare_process
from edpc_ray.storage import Storage


def cpu_share(config: RunConfig, total_cpus: float, reserved: float = 0.0) -> float:
    """Ray CPUs per individual, the one formula: ``individual.num_cpus``, else (0 = auto) an equal split of the
    cluster's ``total_cpus`` less ``reserved`` (a sweep trial's own bundle), rounded down to 0.01 and at most
    1 - ``reserved``;
    1 on a cluster with no CPU yet (a 0-CPU head whose autoscaler adds nodes for the pending actors)."""
    if config.individual.num_cpus > 0:
        return config.individual.num_cpus
    if total_cpus <= 0:
        return 1.0
    # at most 1 - reserved: a K = 1 trial's bundles then sum to one CPU, so two baselines run at once on 2 CPUs
    most = 1.0 - reserved
    return math.floor(min(most, (total_cpus - reserved) / config.evolution.population_size) * 100) / 100


def individual_cpus(config: RunConfig) -> float:
    """``cpu_share`` on the cluster this process is attached to."""
    return cpu_share(config, ray.cluster_resources().get("CPU", 0.0))


@ray.remote(max_restarts=-1, max_task_retries=-1)
class IndividualActor(Member):
    """One individual. After a crash Ray restarts it; ``__init__`` restores from the latest checkpoint."""

    def __init__(self, config: dict[str, Any], storage_uri: str, index: int) -> None:
        run_config = config_from_dict(config)
        torch.set_num_threads(run_config.individual.torch_threads)
        prepare_process(run_config.individual.device)
        super().__init__(run_config, storage_uri, index)

    def node(self) -> tuple[str, int]:
        return ray.get_runtime_context().get_node_id(), os.getpid()


class RayPopulation:
    """K ``IndividualActor`` handles as one ``Population``: each call is K remote calls, then one ``ray.get``."""

    def __init__(self, handles: list[Any]) -> None:
        self.handles = handles

    @classmethod
    def start(cls, config: RunConfig, storage_uri: str, prefix: str) -> RayPopulation:
        """K new actors (or, named ``<prefix>/individual_<k>``, found by an operator or a test: ray.get_actor)."""
        k = config.evolution.population_size
        options: dict[str, Any] = {"num_cpus": individual_cpus(config)}
        if config.individual.device.startswith("cuda"):
            options["num_gpus"] = 1.0 / k
        tree = config.to_dict()
        return cls([
            IndividualActor.options(name=f"{prefix}/individual_{i}", **options).remote(tree, storage_uri, i)
            for i in range(k)
        ])  # fmt: skip

    def __len__(self) -> int:
        return len(self.handles)

    def nodes(self) -> list[tuple[str, int]]:
        return ray.get([a.node.remote() for a in self.handles])

    def start_stage(
        self, stage_index: int, n_agents: int, seeds: list[int], origins: list[list[Origin]] | None
    ) -> None:
        if origins is None:
            ray.get([a.start_stage.remote(stage_index, n_agents, s) for a, s in zip(self.handles, seeds, strict=True)])
            return
        # Ask for every needed agent before any actor switches to its child set (calls run in submission order).
        refs = {o: self.handles[o[0]].agent_weights.remote(o[1]) for o in sorted({o for c in origins for o in c})}
        ray.get([
            a.start_stage.remote(stage_index, n_agents, seed, *[refs[o] for o in child])
            for a, seed, child in zip(self.handles, seeds, origins, strict=True)
        ])  # fmt: skip

    def train_until(self, episodes: int) -> list[TrainReport]:
        return ray.get([a.train_until.remote(episodes) for a in self.handles])

    def validate(
        self, episodes: int, rewards: str, seed: int | None = None, policy: str = "learned",
        members: Sequence[int] | None = None,
    ) -> list[np.ndarray]:  # fmt: skip
        which = range(len(self.handles)) if members is None else members
        return ray.get([self.handles[k].validate.remote(episodes, rewards, seed, policy) for k in which])

    def episode_rewards(self, episodes: int, rewards: str, seed: int | None = None) -> list[np.ndarray]:
        return ray.get([a.episode_rewards.remote(episodes, rewards, seed) for a in self.handles])

    def ends_on_food(self, episodes: int, seed: int) -> list[np.ndarray]:
        return ray.get([a.ends_on_food.remote(episodes, seed) for a in self.handles])

    def weights_finite(self) -> list[bool]:
        return ray.get([a.weights_finite.remote() for a in self.handles])

    def all_agent_weights(self, k: int) -> list[NumpyAgent]:
        return ray.get(self.handles[k].all_agent_weights.remote())

    def checkpoint(self, name: str) -> None:
        ray.get([a.checkpoint.remote(name) for a in self.handles])

    def restore(self, name: str) -> None:
        ray.get([a.restore.remote(name) for a in self.handles])


@ray.remote(num_cpus=0, max_restarts=0)
class EDPCController:
    """Runs Algorithm 1; decides, while the individual actors train."""

    def __init__(self, config: dict[str, Any], storage_uri: str, run_id: str | None, tracking_uri: str) -> None:
        run_config = config_from_dict(config)
        storage = Storage(storage_uri)
        population = RayPopulation.start(run_config, storage_uri, prefix=run_id or storage.uri)
        log = None
        if run_id:
            from edpc_ray.tracking import StageLogger

            log = StageLogger(tracking_uri, run_id, [n for n, _ in run_config.curriculum.stages])
        self.controller = Controller(run_config, population, storage, run_id=run_id, log=log)

    def run(self, resume: bool = False) -> RunSummary:
        return self.controller.run(resume=resume)
