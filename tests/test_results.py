"""Run records and the report rendered from them: Table I / II numbers, s.e., paper values, Fig. 3, determinism.

The rendering tests use hand-made records (fast, no Ray); one integration test writes a record from a real smoke
run on local Ray and checks that ``train`` and ``sweep`` then skip that run.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from edpc_ray.config import ConfigError, load_config
from edpc_ray.controller import CURVE_POINTS, compress_curve
from edpc_ray.report import (
    PAPER_TABLE_I,
    mean_stderr,
    moving_average,
    readme_block,
    readme_markers,
    render_report,
    smooth_run,
    table_i,
    table_ii,
)
from edpc_ray.results import (
    build_record,
    config_differences,
    existing_record,
    load_records,
    record_name,
    write_json_atomic,
)
from tests.conftest import SMOKE, smoke_config

TABLE = {  # (algorithm, sigma, N) -> test reward per seed
    ("edpc", 3.0, 6): [40.0, 44.0, 48.0],
    ("epc", 3.0, 6): [10.0, 20.0, 30.0],
    ("maddpg", 3.0, 6): [-3.0, -1.0],
    ("ra_epc", 3.0, 12): [30.0, 34.0, 32.0],
    ("ra_epc_mutation", 3.0, 12): [41.0, 43.0, 45.0],
    ("edpc", 3.0, 12): [50.0, 52.0, 60.0],
    ("edpc", 1.0, 12): [55.0, 57.0, 59.0],
}


def _record(algorithm: str, sigma: float, n: int, seed: int, reward: float) -> dict:
    stages = (3, 6, 12)[: {6: 2, 12: 3}[n]]
    episodes = [64] * len(stages)
    sets = [f"algorithm={algorithm}", f"env.noise_rate={sigma}", f"seed={seed}"]
    config = load_config(
        SMOKE, [*sets, f"curriculum.stage_agents={list(stages)}", f"curriculum.stage_episodes={episodes}"]
    )
    k = config.evolution.population_size
    n_stages = len(config.curriculum.stages)
    rng = np.random.default_rng(seed)
    curves = [
        {"stage": s, "n_agents": na, "episodes": e, "wall_s": 1.0, "individuals": [
            [[16 * (j + 1), reward * (j + 1) / 4 + float(rng.normal()), 0.0] for j in range(4)] for _ in range(k)
        ]}
        for s, (na, e) in enumerate(config.curriculum.stages)
    ]  # fmt: skip
    summary = {
        "test_rewards": [reward] * k, "test_stderr": 1.5, "selection_rewards": [[reward] * n] * k,
        "selection_fitness": [reward] * k, "excluded": [], "validation": [[[1.0] * na] * k for na, _ in
                                                                          config.curriculum.stages[:-1]],
        "best_individual": 0, "best_of": k, "best_test_reward": reward,
        "reference": {"random": -7.5 if n == 6 else -0.1, "scripted": 114.8 if n == 6 else 120.3},
        "fraction_of_scripted": 0.5, "n_agents": n, "lineage": [None] * n_stages, "curves": curves,
        "run_id": f"run-{algorithm}-{seed}",
    }  # fmt: skip
    return build_record(config, summary, {"sha": "0123456789abcdef", "dirty": False})


@pytest.fixture
def records_dir(tmp_path):
    folder = tmp_path / "results" / "repro"
    for (algorithm, sigma, n), rewards in TABLE.items():
        for seed, reward in enumerate(rewards):
            path = folder / record_name(algorithm, sigma, n, seed)
            write_json_atomic(path, _record(algorithm, sigma, n, seed, reward))
    (folder / "notes.json").write_text('{"not": "a record"}')  # ignored
    return folder


def _row(markdown: str, *first_cells: str) -> list[str]:
    for line in markdown.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[: len(first_cells)] == list(first_cells):
            return cells
    raise AssertionError(f"no row {first_cells} in\n{markdown}")


def test_record_is_strict_json_with_the_run_facts(records_dir):
    path = records_dir / "edpc-sigma3-N12-seed2.json"
    rec = json.loads(path.read_text())  # strict JSON: NaN would have been written as null
    assert len(path.read_text().splitlines()) < 250  # number lists (curves, validation) one per line
    assert [rec[k] for k in ("algorithm", "noise_rate", "n_agents", "seed", "best_of")] == ["edpc", 3.0, 12, 2, 3]
    assert rec["test"] == {"reward": 60.0, "stderr": 1.5, "episodes": 32, "individual_rewards": [60.0] * 3,
                           "best_individual": 0, "excluded": []}  # fmt: skip
    assert rec["commit"]["sha"] == "0123456789abcdef"
    assert [s["n_agents"] for s in rec["stages"]] == [3, 6, 12]
    assert [len(s["validation"][0]) for s in rec["stages"]] == [3, 6, 12]  # last: the output-choosing validation
    assert rec["config"]["curriculum"]["stage_agents"] == [3, 6, 12]
    assert len(load_records(records_dir)) == sum(len(v) for v in TABLE.values())


def test_table_i_cells_mean_stderr_paper_values_and_references(records_dir):
    md = render_report(records_dir, records_dir / "report")["markdown"].read_text()
    head = _row(md, "σ", "N")
    assert head[2:] == ["maddpg (best of 1)", "epc (best of 3)", "edpc (best of 3)", "random", "scripted"]
    row = _row(md, "3", "6")
    se = np.std([40, 44, 48], ddof=1) / math.sqrt(3)
    assert row[4] == f"44.00 ± {se:.2f} (n=3) · paper 37.410"
    assert row[3] == f"20.00 ± {np.std([10, 20, 30], ddof=1) / math.sqrt(3):.2f} (n=3) · paper 0.430"
    assert row[2] == "-2.00 ± 1.00 (n=2) · paper -3.252"
    assert row[5:] == ["-7.50", "114.80"]
    assert _row(md, "3", "12")[2:4] == ["– · paper 0.199", "– · paper 12.618"]  # no run yet: the paper's value
    paper = PAPER_TABLE_I[(1.0, 12)]["edpc"]
    assert _row(md, "1", "12")[4] == f"57.00 ± {2 / math.sqrt(3):.2f} (n=3) · paper {paper:.3f}"
    assert _row(md, "1", "12")[5:] == ["-0.10", "120.30"]


def test_table_ii_rows_are_the_ablations_with_paper_values(records_dir):
    records = load_records(records_dir)
    md = table_ii(records)
    assert _row(md, "N = 12") == ["N = 12", "σ = 1", "σ = 3"]
    base = _row(md, "Baseline (EPC): RA-MADDPG + EPC curriculum (best of 3)")
    assert base[2] == f"32.00 ± {2 / math.sqrt(3):.2f} (n=3) · paper 37.090"
    assert base[1] == "– · paper 50.773"
    assert _row(md, "+ reward-guided mutation (best of 3)")[2].endswith("· paper 48.938")
    assert _row(md, "+ mutation + reward-proportionate selection (EDPC) (best of 3)")[2].startswith("54.00 ± ")
    assert "N = 6" not in md  # no ablation records at N = 6
    assert "ra_epc" not in table_i(records)


def test_report_is_deterministic_and_draws_non_trivial_figures(records_dir, tmp_path):
    a = render_report(records_dir, tmp_path / "a")
    b = render_report(records_dir, tmp_path / "b")
    assert set(a) == {"markdown", "fig3_N6", "fig3_N12"}
    assert a["markdown"].read_bytes() == b["markdown"].read_bytes()
    assert "![Fig. 3, N = 12](fig3_N12.png)" in a["markdown"].read_text()
    import matplotlib.image

    for key, panels in (("fig3_N6", 1), ("fig3_N12", 2)):  # one panel per sigma: N = 12 has sigma 1 and 3
        assert a[key].read_bytes() == b[key].read_bytes()
        assert a[key].stat().st_size > 10_000
        pixels = matplotlib.image.imread(a[key])
        assert pixels.shape[1] == 420 * panels
        assert pixels[..., :3].std() > 0.05  # lines and bands, not a blank canvas


def test_report_command_renders_from_records_alone(records_dir, tmp_path, capsys):
    from edpc_ray.main import cli

    assert cli(["report", "--results", str(records_dir), "--out", str(tmp_path / "out")]) == 0
    printed = capsys.readouterr().out
    assert "## Table I" in printed and "fig3_N12.png" in printed
    assert (tmp_path / "out" / "report.md").read_text() == render_report(records_dir, tmp_path / "b")[
        "markdown"
    ].read_text()
    assert cli(["report", "--results", str(tmp_path / "missing")]) == 2
    assert "no results folder" in capsys.readouterr().err


def test_report_readme_rewrites_only_the_marked_block(records_dir, tmp_path, capsys):
    from edpc_ray.main import cli

    begin, end = readme_markers(records_dir)
    readme = tmp_path / "README.md"
    readme.write_text(f"# Title\n\nbefore\n{begin}\nstale table\n{end}\nafter\n")
    args = ["report", "--results", str(records_dir), "--out", str(tmp_path / "out"), "--readme", str(readme)]
    assert cli(args) == 0 and "results block rewritten" in capsys.readouterr().out
    text = readme.read_text()
    assert text.startswith(f"# Title\n\nbefore\n{begin}\n**Table I**") and text.endswith(f"{end}\nafter\n")
    assert "stale table" not in text and table_i(load_records(records_dir)) in text
    assert "](out/fig3_N12.png)" in text  # figure links relative to the README
    assert cli(args) == 0 and "already up to date" in capsys.readouterr().out and readme.read_text() == text
    readme.write_text("no markers\n")
    assert cli(args) == 2 and "must hold the lines" in capsys.readouterr().err
    assert readme.read_text() == "no markers\n"


def test_the_readme_results_block_is_the_report_of_the_committed_records():
    """README's Results tables are the committed records' report (after adding records: report --readme)."""
    root = SMOKE.parent.parent
    text = (root / "README.md").read_text()
    begin, end = readme_markers("results/repro")
    block = text.split(begin + "\n", 1)[1].split(end, 1)[0]
    pngs = sorted((root / "results/repro/report").glob("fig3_N*.png"), key=lambda p: int(p.stem.split("_N")[1]))
    figures = [f"results/repro/report/{p.name}" for p in pngs]
    assert block == readme_block(load_records(root / "results" / "repro"), figures), (
        "README.md's results block is stale: python -m edpc_ray.main report --results results/repro --readme"
    )


def test_mean_stderr_moving_average_and_curve_compression():
    assert mean_stderr([1.0, 2.0, 3.0]) == pytest.approx((2.0, 1 / math.sqrt(3), 3))
    assert math.isnan(mean_stderr([4.0])[1])
    x = np.array([10.0, 20.0, 30.0, 40.0])
    assert moving_average(x, np.array([1.0, 2.0, 3.0, 4.0]), 20).tolist() == [1.0, 1.5, 2.5, 3.5]
    x, y = np.array([10.0, 20.0, 30.0, 40.0]), np.array([1.0, 2.0, 30.0, 40.0])
    assert smooth_run(x, y, [20], window=100).tolist() == [1.0, 1.5, 30.0, 35.0]  # restarts after the stage at 20
    points = [(16 * (i + 1), float(i), float(2 * i)) for i in range(1000)]
    curve = compress_curve(points)
    assert len(curve) == CURVE_POINTS
    assert curve[-1][0] == 16_000 and curve[0] == [160, 9.0, 4.5]  # episodes at the group's end, true, received
    assert compress_curve(points[:3]) == [[16, 0.0, 0.0], [32, 2.0, 1.0], [48, 4.0, 2.0]]


def test_sweep_skips_points_whose_record_exists(records_dir, capsys):
    from edpc_ray.sweep import run_sweep

    sets = [f"results_dir={records_dir.parent}", "name=repro", "curriculum.stage_agents=[3, 6]", "env.noise_rate=3"]
    config = load_config(SMOKE, [*sets, "curriculum.stage_episodes=[64, 64]"])  # as the records were made
    out = run_sweep(config, {"algorithm": ["edpc", "epc"]}, seeds=2)  # every point recorded: no trial starts
    assert [r["trial"] for r in out] == ["edpc-sigma3-seed0", "edpc-sigma3-seed1",
                                         "epc-sigma3-seed0", "epc-sigma3-seed1"]  # fmt: skip
    assert [r["test_reward"] for r in out] == [40.0, 44.0, 10.0, 20.0]
    assert capsys.readouterr().out.count("its record exists") == 4
    other = load_config(SMOKE, [*sets, "curriculum.stage_episodes=[640, 640]"])  # another schedule: not its result
    with pytest.raises(ConfigError, match=r"edpc-sigma3-N6-seed0.json was made with other settings") as err:
        run_sweep(other, {"algorithm": ["edpc"]}, seeds=1)
    assert "curriculum.stage_episodes: [640, 640] here, [64, 64] there" in str(err.value)
    assert config_differences(other, json.loads((records_dir / "edpc-sigma3-N6-seed0.json").read_text())) == [
        "curriculum.stage_episodes"
    ]
    # a field the code gained after a record was made: the record ran with its default
    record = json.loads((records_dir / "edpc-sigma3-N6-seed0.json").read_text())
    del record["config"]["learner"]["lr_decay_updates"]
    assert config_differences(config, record) == []
    changed = load_config(SMOKE, [*sets, "curriculum.stage_episodes=[64, 64]", "learner.lr_decay_updates=10"])
    assert config_differences(changed, record) == ["learner.lr_decay_updates"]


@pytest.mark.ray
@pytest.mark.slow
def test_smoke_run_writes_its_record_and_train_then_skips(ray_local, tmp_path, capsys):
    from mlflow.tracking import MlflowClient

    from edpc_ray.main import cli

    sets = [f"tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}", f"storage_path={tmp_path / 'runs'}",
            f"results_dir={tmp_path / 'results'}", "seed=5"]  # fmt: skip
    argv = ["train", "--config", str(SMOKE), *(x for s in sets for x in ("--set", s))]
    assert cli(argv) == 0
    config = smoke_config(tmp_path, f"results_dir={tmp_path / 'results'}", "seed=5")
    path = existing_record(config)
    assert path == tmp_path / "results" / "smoke" / "edpc-sigma3-N6-seed5.json"
    rec = json.loads(path.read_text())
    assert [rec[k] for k in ("algorithm", "noise_rate", "n_agents", "seed", "best_of")] == ["edpc", 3.0, 6, 5, 3]
    assert np.isfinite(rec["test"]["reward"]) and rec["test"]["stderr"] > 0 and rec["test"]["episodes"] == 32
    assert rec["reference"]["scripted"] > rec["reference"]["random"]
    assert rec["stages"][0]["lineage"] is None and len(rec["stages"][1]["lineage"]["children"]) == 3
    assert [len(s["validation"]) for s in rec["stages"]] == [3, 3]
    assert [len(s["validation"][0]) for s in rec["stages"]] == [3, 6]
    assert [c["n_agents"] for c in rec["curves"]] == [3, 6]
    first = rec["curves"][0]["individuals"][0]
    assert [p[0] for p in first] == [16, 32, 48, 64]  # one point per round of 16 games, <= CURVE_POINTS
    assert all(len(ind) <= CURVE_POINTS for c in rec["curves"] for ind in c["individuals"])
    assert rec["config"]["results_dir"] == str(tmp_path / "results")
    assert rec["commit"] is None or len(rec["commit"]["sha"]) == 40

    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("smoke")
    assert len(client.search_runs([experiment.experiment_id])) == 1
    capsys.readouterr()
    assert cli(argv) == 0  # the record exists: no second run
    assert "its record exists" in capsys.readouterr().out
    assert len(client.search_runs([experiment.experiment_id])) == 1

    md = render_report(path.parent, tmp_path / "report")["markdown"].read_text()
    assert _row(md, "3", "6")[2].startswith(f"{rec['test']['reward']:.2f} ± – (n=1) · paper 37.410")


@pytest.mark.parametrize(("layout", "stages"), [("n6", (3, 6)), ("n12", (3, 6, 12))])
def test_repro_configs_keep_the_papers_structure(layout, stages):
    root = SMOKE.parent / "repro"
    for algorithm in ("edpc", "epc", "maddpg", "r_maddpg", "ra_epc", "ra_epc_mutation"):
        c = load_config(root / f"{layout}.yaml", [f"algorithm={algorithm}"])
        ev = c.evolution
        assert (c.name, c.results_dir, c.env.truncation) == ("repro", "results", 2.0)
        assert (ev.mutation_prob, ev.selection_alpha, ev.validation_episodes, ev.test_episodes) == (0.25, 3, 25, 10_000)
        assert ev.validation_rewards == "noisy" and ev.top_n == 2
        if c.curriculum.enabled:
            assert ev.population_size == 3 and tuple(n for n, _ in c.curriculum.stages) == stages
        else:  # baselines: one system at the final N for the curriculum's total episodes
            assert ev.population_size == 1
            assert c.curriculum.stages == ((stages[-1], sum(c.curriculum.stage_episodes)),)


@pytest.mark.ray
@pytest.mark.slow
def test_sweep_trials_write_records_to_a_resolved_path_then_skip(ray_local, tmp_path, monkeypatch, capsys):
    from mlflow.tracking import MlflowClient

    from edpc_ray.sweep import run_sweep

    monkeypatch.chdir(tmp_path)  # a relative results_dir is the driver's, not the trial's working directory
    config = smoke_config(tmp_path, "name=sweeprec", "results_dir=results")
    first = run_sweep(config, {"env.noise_rate": [0.0, 3.0]}, seeds=1)
    paths = [tmp_path / "results" / "sweeprec" / f"edpc-sigma{s}-N6-seed0.json" for s in (0, 3)]
    records = [json.loads(p.read_text()) for p in paths]
    assert [r["test"]["reward"] for r in records] == pytest.approx([r["test_reward"] for r in first])
    assert [r["run_id"] for r in records] == [r["run_id"] for r in first]
    capsys.readouterr()
    again = run_sweep(config, {"env.noise_rate": [0.0, 3.0]}, seeds=1)
    assert capsys.readouterr().out.count("its record exists") == 2
    assert [r["test_reward"] for r in again] == pytest.approx([r["test_reward"] for r in first])
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name("sweeprec").experiment_id])
    assert sorted(r.data.tags.get("sweep_parent", "child") for r in runs) == ["child", "child", "true"]  # one sweep


def test_a_record_names_the_commit_its_run_started_on():
    """The run's processes import the code at its start: a checkout changed while it ran is named, not hidden."""
    from edpc_ray.results import run_commit

    start, later = {"sha": "a" * 40, "dirty": False}, {"sha": "b" * 40, "dirty": False}
    assert run_commit(start, start) == start
    assert run_commit(start, later) == {"sha": "a" * 40, "dirty": True, "end_sha": "b" * 40}
    assert run_commit(start, {**start, "dirty": True}) == {"sha": "a" * 40, "dirty": True, "end_sha": "a" * 40}
    assert run_commit(None, later) is None and run_commit(start, None) == start
