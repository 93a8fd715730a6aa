"""Algorithm 1 without Ray: the controller over in-process individuals (``LocalPopulation``), tiny settings.

The lineage is shipped agent for agent, the same seed makes the same decisions, and a run stopped after a stage
resumes from ``controller.json`` to the very result of an uninterrupted run. The Ray shell is in test_pipeline.
"""

from __future__ import annotations

import math

import pytest
import torch

from edpc_ray.controller import RECORD, Controller, ControllerRecord, RunSummary
from edpc_ray.population import LocalPopulation
from edpc_ray.storage import Storage
from tests.conftest import smoke_config

TINY = ("curriculum.stage_episodes=[32, 16]", "evolution.test_episodes=16")  # smoke: N = 3 -> 6, K = 3


class Crash(RuntimeError):
    pass


class CrashingPopulation(LocalPopulation):
    """Stops the run at the first training call of stage ``crash_at`` (a driver killed mid-stage)."""

    crash_at = 1

    def start_stage(self, stage_index, n_agents, seeds, origins) -> None:
        super().start_stage(stage_index, n_agents, seeds, origins)
        self.stage_index = stage_index

    def train_until(self, episodes):
        if self.stage_index >= self.crash_at:
            raise Crash(f"stopped in stage {self.stage_index}")
        return super().train_until(episodes)


def _controller(tmp, *overrides, population=LocalPopulation) -> tuple[Controller, Storage]:
    config = smoke_config(tmp, *TINY, *overrides)
    storage = Storage(str(tmp / "run"))
    return Controller(config, population(config, storage.uri), storage, run_id="run0"), storage


def _agents(storage: Storage, k: int, name: str) -> list[dict[str, torch.Tensor]]:
    return storage.child(f"individual_{k}").load_torch(name)["state"]["agents"]


def _same_result(a: RunSummary, b: RunSummary) -> None:
    assert a.lineage == b.lineage
    assert a.validation == b.validation
    assert a.selection_fitness == b.selection_fitness
    assert a.test_rewards == b.test_rewards
    assert a.reference == b.reference
    strip = [[{k: v for k, v in c.items() if k != "wall_s"} for c in x.curves] for x in (a, b)]
    assert strip[0] == strip[1]


@pytest.fixture(scope="module")
def whole(tmp_path_factory) -> tuple[Controller, Storage, RunSummary]:
    """One uninterrupted run at seed 0, shared by the tests of this module."""
    torch.set_num_threads(1)
    controller, storage = _controller(tmp_path_factory.mktemp("whole"))
    return controller, storage, controller.run()


def test_lineage_ships_the_parents_agents_and_the_record_keeps_its_layout(whole):
    controller, storage, summary = whole
    assert summary.lineage[0] is None and len(summary.lineage) == 2
    children = summary.lineage[1]["children"]
    assert len(children) == 3 and summary.n_agents == 6 and summary.best_of == 3
    for k, child in enumerate(children):
        start = _agents(storage, k, "stage_1_start.pt")
        assert len(start) == 6 == len(child["lineage"])
        for pos, origin in enumerate(child["lineage"]):
            parent = _agents(storage, origin["parent"], "stage_0.pt")[origin["agent"]]
            assert parent.keys() == start[pos].keys()
            assert all(torch.equal(parent[key], start[pos][key]) for key in parent), (k, pos)
    record = storage.load_json(RECORD)
    assert set(record) == {"finished_stages", "lineage", "validation", "run_id", "curves", "nodes", "stage_episodes"}
    assert record["finished_stages"] == [0, 1] and record["run_id"] == "run0"
    assert record["stage_episodes"] == [32, 16] and [c["stage"] for c in record["curves"]] == [0, 1]
    assert len(record["validation"]) == 1 and len(record["validation"][0]) == 3  # boundary 1: K individuals
    assert record["validation"] == summary.validation and record["lineage"] == summary.lineage
    assert ControllerRecord.from_json(record, controller.config).to_json() == record
    assert storage.load_json("summary.json") == summary.to_dict()
    assert "run_id" not in summary.to_dict()  # filled in by the driver, as before
    best = summary.test_rewards[summary.best_individual]
    assert summary.best_test_reward == best and summary.excluded == []
    assert math.isfinite(best) and summary.reference["scripted"] > summary.reference["random"]


def test_idle_agents_are_the_agents_ending_few_games_on_a_food_and_decide_nothing(whole, monkeypatch):
    """The diagnostic plays each individual's mode on noise-free games of its own seed: recomputing it gives the same
    agents, it moves no individual's validation stream, and an agent below IDLE_ON_FOOD is listed."""
    from edpc_ray.individual import EVAL_BATCH, IDLE_ON_FOOD, Individual
    from edpc_ray.seeding import derive_seed

    controller, _, _ = whole
    individuals = [m.individual for m in controller.population.members]
    counters = [ind._validations for ind in individuals]
    seed = derive_seed(controller.config.seed, "on_food", 1)
    shares = [ind.ends_on_food(EVAL_BATCH, "mode", seed) for ind in individuals]
    assert controller._idle_agents(1) == [[i for i, s in enumerate(share) if s < IDLE_ON_FOOD] for share in shares]
    assert [ind._validations for ind in individuals] == counters
    real = Individual.ends_on_food
    monkeypatch.setattr(Individual, "ends_on_food", lambda self, *a: real(self, *a) * [1, 0, 1, 1, 1, 1])
    assert all(1 in agents for agents in controller._idle_agents(1))  # agent 1 "never on a food": idle
    assert controller._idle_agents(1, excluded=(0,))[0] == []  # an excluded individual's count means nothing


def test_the_same_seed_makes_the_same_decisions(whole, tmp_path):
    again = _controller(tmp_path / "again", "seed=0")[0].run()
    other = _controller(tmp_path / "other", "seed=1")[0].run()
    _same_result(whole[2], again)
    assert whole[2].validation != other.validation and whole[2].test_rewards != other.test_rewards


def test_a_run_stopped_mid_stage_resumes_to_the_uninterrupted_result(whole, tmp_path):
    stopped, storage = _controller(tmp_path / "stopped", population=CrashingPopulation)
    with pytest.raises(Crash):
        stopped.run()
    assert storage.load_json(RECORD)["finished_stages"] == [0]  # stage 0 committed, stage 1 lost
    again, _ = _controller(tmp_path / "stopped")  # a new driver: its individuals restore from latest.pt
    _same_result(whole[2], again.run(resume=True))


def test_resume_without_a_record_starts_at_the_first_stage(tmp_path):
    controller, storage = _controller(tmp_path, "curriculum.stage_agents=[3]", "curriculum.stage_episodes=[16]")
    summary = controller.run(resume=True)
    assert storage.load_json(RECORD)["finished_stages"] == [0] and summary.lineage == [None]


def test_an_old_record_without_episode_counts_reads_as_configured(tmp_path):
    config = smoke_config(tmp_path, *TINY)  # n_envs 16: 32 and 16 episodes are whole rounds
    old = {"finished_stages": [0, 1], "lineage": [None, {"children": []}], "validation": [[[1.0, 2.0, 3.0]]],
           "run_id": "abc"}  # fmt: skip
    record = ControllerRecord.from_json(old, config)
    assert [s.episodes for s in record.stages] == [32, 16]
    assert record.stages[1].validation == [[1.0, 2.0, 3.0]] and record.stages[0].validation is None
    tree = record.to_json()
    assert {k: tree[k] for k in old} == old and tree["curves"] == [] and tree["stage_episodes"] == [32, 16]


class FallingBackPopulation(LocalPopulation):
    """After the first training call, individual 0 restarts from the start of its stage, as an actor does whose
    ``latest.pt`` is unreadable (``population.load_latest`` falls back to the newest stage checkpoint)."""

    fell_back = False

    def train_until(self, episodes):
        reports = super().train_until(episodes)
        if not self.fell_back:
            self.fell_back = True
            member = self.members[0]
            member._restore(member.storage.load_torch("stage_0_start.pt"))
        return reports


def test_an_individual_that_fell_back_to_its_stage_start_trains_the_whole_stage(tmp_path):
    controller, storage = _controller(
        tmp_path, "curriculum.stage_agents=[3]", "curriculum.stage_episodes=[32]", population=FallingBackPopulation
    )
    summary = controller.run()
    assert controller.population.fell_back
    played = [storage.child(f"individual_{k}").load_torch("stage_0.pt")["state"]["counters"][0] for k in range(3)]
    assert played == [controller.record.stages[0].episodes] * 3 == [32] * 3  # not 16 for individual 0
    episodes = [point[0] for point in summary.curves[0]["individuals"][0]]
    assert episodes == [16, 32]  # the re-trained round replaces the lost one in the learning curve


def test_idle_agent_repairs_made_during_a_stage_are_said_with_their_stage_and_individual(tmp_path, monkeypatch, capsys):
    """``learner.idle_repair_every``: a copy made inside an individual's training reaches the progress lines."""
    import numpy as np

    from edpc_ray.individual import Individual

    def ends_on_food(self, episodes, policy="mode", seed=None):  # agent 1 never on a food, agent 0 always
        return np.array([1.0, 0.0] + [0.6] * (self.n_agents - 2))

    monkeypatch.setattr(Individual, "ends_on_food", ends_on_food)
    controller, _ = _controller(tmp_path, "learner.idle_repair_every=1", "evolution.population_size=1",
                                "curriculum.stage_episodes=[48, 16]")  # fmt: skip
    controller.run()
    said = capsys.readouterr().out
    assert "stage 1/2 N=3 ind 0: after " in said and "idle agent 1 <- copy of agent 0" in said
    assert "stage 2/2 N=6 ind 0: after " in said
