"""Shared checkpoint storage: an individual killed on one node comes back on another node from its checkpoint.

Two simulated nodes (``ray.cluster_utils.Cluster``) with a custom resource each to pin actors, and one directory
both reach as ``storage_path`` (on one machine every folder is "shared"; on a cluster it is a bucket or a mount).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from edpc_ray.storage import Storage
from tests.conftest import smoke_config

pytestmark = [pytest.mark.ray, pytest.mark.slow]


@pytest.fixture
def nodes_a_and_b():
    """Head "node_a" and worker "node_b", 1 CPU each, on this machine; the driver connected to them."""
    import ray
    from ray.cluster_utils import Cluster

    if ray.is_initialized():
        ray.shutdown()
    cluster = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": 1, "resources": {"node_a": 1}, "include_dashboard": False},
    )
    try:
        cluster.add_node(num_cpus=1, resources={"node_b": 1})
        cluster.wait_for_nodes()
        ray.init(address=cluster.address)
        yield cluster
    finally:
        ray.shutdown()  # before the nodes go: a driver may not outlive its node
        cluster.shutdown()


def _start_weights(storage: Storage) -> list[dict[str, np.ndarray]]:
    return [{k: v.numpy() for k, v in a.items()} for a in storage.load_torch("stage_0_start.pt")["state"]["agents"]]


def test_actor_restarted_on_another_node_restores_from_shared_storage(nodes_a_and_b, tmp_path):
    import ray

    from edpc_ray.actors import IndividualActor

    config = smoke_config(tmp_path).to_dict()
    storage_uri = Storage(str(tmp_path / "runs")).child("x").uri
    index, seed, n_agents = 1, 1234, 3

    first = IndividualActor.options(num_cpus=0.5, resources={"node_a": 0.01}).remote(config, storage_uri, index)
    assert ray.get(first.start_stage.remote(0, n_agents, seed), timeout=120) == n_agents
    report = ray.get(first.train_until.remote(16), timeout=300)  # one round of 16 games, then latest.pt
    node_a, pid_a = ray.get(first.node.remote())
    before = [ray.get(first.agent_weights.remote(k)) for k in range(n_agents)]

    ckpt_dir = Storage(storage_uri).child(f"individual_{index}")
    latest = ckpt_dir.load_torch("latest.pt")
    assert latest["n_agents"] == n_agents and latest["seed"] == seed
    assert latest["state"]["counters"][0] == 16 == report.episodes  # episodes done: the trained state
    assert latest["state"]["counters"][2] > 0  # learner updates happened: the weights moved since the start
    assert any(
        not np.array_equal(w, s[name]) for a, s in zip(before, _start_weights(ckpt_dir), strict=True)
        for name, w in a.items()
    )  # fmt: skip

    ray.kill(first, no_restart=True)  # for good: Ray does not bring it back
    with pytest.raises(ray.exceptions.RayActorError):
        for _ in range(60):  # the kill is asynchronous: a call that reaches the actor before it still runs
            ray.get(first.node.remote(), timeout=60)
            time.sleep(1)

    second = IndividualActor.options(num_cpus=0.5, resources={"node_b": 0.01}).remote(
        config, storage_uri, index
    )  # __init__ finds latest.pt and restores from it
    node_b, pid_b = ray.get(second.node.remote(), timeout=120)
    assert node_b != node_a and pid_b != pid_a
    alive = {n["NodeID"]: n["Resources"] for n in ray.nodes() if n["Alive"]}
    assert "node_a" in alive[node_a] and "node_b" in alive[node_b]

    after = [ray.get(second.agent_weights.remote(k)) for k in range(n_agents)]
    for k, (a, b) in enumerate(zip(before, after, strict=True)):
        assert a.keys() == b.keys(), k
        for name in a:
            assert a[name].dtype == b[name].dtype and a[name].shape == b[name].shape, (k, name)
            assert a[name].tobytes() == b[name].tobytes(), f"agent {k} {name} differs after the restore"
