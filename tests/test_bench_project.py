"""``bench train --project``: the projection arithmetic (pure) and one real measured projection of a tiny config."""

from __future__ import annotations

import pytest

from edpc_ray.bench.project import Rates, format_projection, project, resolve_config, share
from edpc_ray.config import load_config
from edpc_ray.individual import EVAL_BATCH


def _paper(*overrides: str):
    return load_config(resolve_config("paper"), list(overrides))


def test_projection_adds_stages_shares_cores_and_counts_validation_and_test():
    config = _paper("individual.n_envs=32")
    rates = {n: Rates(n, round_s=float(n), updates_per_episode=0.25, eval_s_per_episode=0.001) for n in (3, 6, 12)}
    costs = project(config, rates, cores=2)
    assert [(c.n_agents, c.episodes) for c in costs] == [(3, 100_000), (6, 50_016), (12, 50_016)]  # whole rounds
    assert costs[0].individual_s == pytest.approx(3125 * 3.0)  # 100,000 / 32 rounds of 3 s
    assert costs[0].train_s == pytest.approx(1.5 * costs[0].individual_s)  # K = 3 individuals on 2 cores
    assert costs[0].updates == 25_000
    # T_m = 25 at the stage's end, one EVAL_BATCH of mode games counting idle agents, and one per 1,000 updates
    # for the idle-agent repair's checks (25 in stage 1, 12 in stage 3's 12,504 updates)
    assert costs[0].validation_s == pytest.approx((25 + 26 * EVAL_BATCH) * 0.001 * 1.5)
    assert costs[-1].validation_s == pytest.approx((10_000 + 25 + 13 * EVAL_BATCH) * 0.001 * 1.5)  # + T_o = 1e4
    no_repair = project(_paper("individual.n_envs=32", "learner.idle_repair_every=0"), rates, cores=2)
    assert no_repair[0].validation_s == pytest.approx((25 + EVAL_BATCH) * 0.001 * 1.5)
    assert share(config, cores=16) == 1.0  # more cores than individuals: no sharing
    text = format_projection(config, costs, rates, cores=2)
    assert "total projected wall time" in text and "NOT met" in text


def test_baselines_project_one_stage_at_the_final_size():
    config = _paper("algorithm=maddpg")
    rates = {12: Rates(12, 1.0, 0.25, 0.001)}
    (only,) = project(config, rates, cores=2)
    assert only.n_agents == 12 and only.episodes >= 200_000
    assert only.train_s == only.individual_s  # K = 1


def test_unknown_config_names_the_known_ones():
    with pytest.raises(SystemExit, match=r"known names: .*'paper'"):
        resolve_config("papr")


def test_measured_projection_of_the_smoke_config(capsys):
    from edpc_ray.bench.train import main

    assert main(["--project", "smoke", "--rounds", "1", "--cores", "2"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("edpc_ray bench train --project: CPU ")
    assert "projection for 'smoke' (edpc): K = 3" in out
    assert out.count("\n    ") >= 2  # one row per stage (N = 3 and N = 6)
