"""The config tree is strict: unknown keys, wrong types and cross-field violations name the dotted path."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from edpc_ray.config import (
    ALGORITHMS,
    ConfigError,
    LearnerConfig,
    RunConfig,
    config_from_dict,
    load_config,
    without_preset,
)
from edpc_ray.results import BEFORE_FIELD, check_record_matches

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = sorted((ROOT / "configs").glob("*.yaml"))


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_every_shipped_config_loads(path):
    config = load_config(path)
    assert config.algorithm in ALGORITHMS


def test_paper_settings():
    c = load_config(CONFIGS[[p.name for p in CONFIGS].index("paper.yaml")])
    assert c.curriculum.stages == ((3, 100_000), (6, 50_000), (12, 50_000))
    ev = c.evolution
    assert (ev.population_size, ev.mutation_prob, ev.validation_episodes, ev.selection_alpha) == (3, 0.25, 25, 3.0)
    assert (ev.test_episodes, c.env.truncation, ev.top_n) == (10_000, 2.0, 2)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["learner.lrr=1"], "unknown key learner.lrr"),
        (["envv.noise_rate=1"], "unknown key envv"),
        (["learner.lr_actor=abc"], "learner.lr_actor must be a finite number"),
        (["learner.batch_size=1.5"], "learner.batch_size must be an integer"),
        (["evolution.mutation=3"], "evolution.mutation must be true or false"),
        (["env.noise_rate=-1"], "env.noise_rate"),
        (["env.truncation=0"], "env.truncation"),
        (["env.n_agents=0"], "env.n_agents must be an integer >= 1"),
        (["learner.variant=foo"], "learner.variant must be one of maddpg, r_maddpg, a_maddpg, ra_maddpg"),
        (["algorithm=foo"], "algorithm must be one of"),
        (["curriculum.stage_agents=[3, 5]", "curriculum.stage_episodes=[1, 1]"], "must double each stage"),
        (["curriculum.stage_episodes=[1, 1]"], "curriculum.stage_episodes must have one entry per stage"),
        (["algorithm=maddpg", "curriculum.enabled=true"], "curriculum.enabled=true contradicts algorithm=maddpg"),
        (["learner.lr_actor=1e400"], "learner.lr_actor must be a finite number"),
        (["learner.hidden=true"], "learner.hidden must be an integer"),
        (["learner.gamma=2"], "learner.gamma must be in [0, 1]"),
        (["learner.exploration_epsilon=1.5"], "learner.exploration_epsilon must be in [0, 1]"),
        (
            ["learner.warmup_transitions=2000", "learner.replay_capacity=1000"],
            "learner.warmup_transitions (2000) must be <= learner.replay_capacity (1000)",
        ),
        (
            ["learner.replay_capacity=16", "learner.warmup_transitions=0", "individual.n_envs=32"],
            "learner.replay_capacity (16) must be >= individual.n_envs (32)",
        ),
        (["learner.lr_final=0"], "learner.lr_final"),
        (["name=[a]"], "name must be a string"),
        (["curriculum.stage_agents=3"], "curriculum.stage_agents must be a list"),
        (["curriculum.stage_agents=[3, x]"], "curriculum.stage_agents[1] must be an integer"),
        (["learner=3"], "learner must be a section (mapping)"),
        (["evolution.top_n=4", "algorithm=epc"], "evolution.top_n (4) must be <= evolution.population_size"),
        (["individual.device=tpu"], "individual.device must be"),
        (["evolution.pairing=random"], "evolution.pairing must be one of with_replacement, distinct"),
        (["evolution.pairing=distinct", "evolution.top_n=1"], "evolution.pairing=distinct needs evolution.top_n >= 2"),
        (["nokey"], "--set expects key=value"),
    ],
)
def test_bad_values_name_the_field(overrides, message):
    with pytest.raises(ConfigError) as err:
        load_config(None, overrides)
    assert message in str(err.value)


def test_a_quoted_number_is_refused_and_an_int_is_a_float(tmp_path):
    path = tmp_path / "quoted.yaml"
    path.write_text('learner:\n  lr_actor: "3e-4"\n')
    with pytest.raises(ConfigError, match=r"learner\.lr_actor must be a finite number, got '3e-4'"):
        load_config(path)
    path.write_text("learner:\n  lr_actor: 1\n")
    lr = load_config(path).learner.lr_actor
    assert lr == 1.0 and type(lr) is float


def test_sections_built_directly_raise_config_errors_and_are_frozen():
    with pytest.raises(ConfigError, match=r"learner\.variant must be one of maddpg, r_maddpg, a_maddpg, ra_maddpg"):
        LearnerConfig(variant="foo")
    with pytest.raises(ConfigError, match=r"learner\.actor_gradient must be one of gumbel, expected, greedy"):
        LearnerConfig(actor_gradient="reinforce")
    with pytest.raises(ConfigError, match=r"learner\.n_step"):
        LearnerConfig(n_step=0)
    with pytest.raises(ConfigError, match=r"learner\.bootstrap must be one of policy, greedy, double"):
        LearnerConfig(bootstrap="max")
    allowed = r"allowed: actor_delay, actor_gradient, actor_values, actor_warmup, batch_size, bootstrap, "
    with pytest.raises(ConfigError, match=r"unknown key learner\.lrr in learner; " + allowed):
        LearnerConfig(lrr=1)
    with pytest.raises(ValueError, match="frozen"):
        load_config(None).learner.hidden = 8  # type: ignore[misc]


def test_scientific_notation_is_a_number_and_presets_apply():
    c = load_config(None, ["learner.lr_actor=3e-4", "curriculum.stage_episodes=[1e5, 5e4, 5e4]"])
    assert c.learner.lr_actor == 3e-4 and c.curriculum.stage_episodes == (100_000, 50_000, 50_000)
    epc = load_config(None, ["algorithm=epc"])
    assert (epc.learner.variant, epc.evolution.parent_selection, epc.evolution.mutation) == ("a_maddpg", "top_n", False)
    agree = load_config(None, ["algorithm=epc", "evolution.mutation=false", "learner.variant=a_maddpg"])
    assert agree == epc  # restating the preset is fine
    maddpg = load_config(None, ["algorithm=maddpg"])
    assert maddpg.curriculum.stages == ((12, 200_000),)  # the target N for the sum of the stages' episodes
    tree = without_preset(epc.to_dict())
    assert "variant" not in tree["learner"] and "algorithm" not in tree


def test_a_setting_that_contradicts_the_preset_names_both(tmp_path):
    with pytest.raises(ConfigError) as err:
        load_config(None, ["algorithm=epc", "evolution.mutation=true"])
    assert str(err.value) == (
        "evolution.mutation=true contradicts algorithm=epc, whose preset sets evolution.mutation=false: drop the "
        "setting or choose another algorithm (algorithms with evolution.mutation=true: edpc, ra_epc_mutation)"
    )
    path = tmp_path / "mlp.yaml"
    path.write_text("algorithm: maddpg\nlearner:\n  variant: ra_maddpg\n")
    with pytest.raises(ConfigError, match=r"learner\.variant=ra_maddpg contradicts algorithm=maddpg, whose preset "
                                          r"sets learner\.variant=maddpg"):  # fmt: skip
        load_config(path)
    with pytest.raises(ConfigError, match=r"evolution\.mutation must be true or false"):  # the value's own error first
        load_config(None, ["algorithm=epc", "evolution.mutation=3"])
    mixed = load_config(path, check_preset=False)  # a sweep's base: the explicit setting wins
    assert (mixed.algorithm, mixed.learner.variant) == ("maddpg", "ra_maddpg")


def test_a_stored_config_is_rebuilt_as_it_was_and_checks_across_sections():
    mixed = load_config(None, ["algorithm=epc", "evolution.mutation=true"], check_preset=False)
    assert config_from_dict(mixed.to_dict()) == mixed  # an actor's or a resumed run's copy
    with pytest.raises(ConfigError, match="MLP networks that exist only for a fixed N"):
        config_from_dict({"algorithm": "maddpg", "curriculum": {"enabled": True}})
    assert RunConfig.model_validate(mixed.to_dict()).to_dict() == mixed.to_dict()


def test_repro_record_config_still_matches():
    """The N = 6 reproduction's records compare equal to the config that made them (skip-if-recorded)."""
    record = ROOT / "results" / "repro" / "edpc-sigma3-N6-seed0.json"
    c = load_config(ROOT / "configs" / "repro" / "n6.yaml", ["algorithm=edpc", "env.noise_rate=3"])
    assert check_record_matches(c, record)["config"]["algorithm"] == "edpc"
    stored = json.loads(record.read_text())["config"]
    paths = ("tracking_uri", "storage_path", "results_dir")
    ours = {k: v for k, v in json.loads(json.dumps(c.to_dict())).items() if k not in paths}
    ours["individual"]["num_cpus"] = stored["individual"]["num_cpus"]  # set by the sweep per trial (its CPU share)
    defaults = json.loads(json.dumps(type(c)().to_dict()))
    for section, fields in ours.items():  # fields added since the records were made: as the code ran before them
        if isinstance(fields, dict):
            for key in set(fields) - set(stored[section]):
                before = BEFORE_FIELD.get(f"{section}.{key}", defaults[section][key])
                assert fields.pop(key) == before, f"{section}.{key}"
    assert ours == {k: v for k, v in stored.items() if k not in paths}
    # today's defaults for the fields whose default changed since: not the run that made the record
    changed_defaults = (("actor_gradient", "greedy"), ("bootstrap", "greedy"), ("exploration_epsilon", 0.1),
                        ("idle_repair_every", 1000))  # fmt: skip
    for key, value in changed_defaults:
        changed = load_config(ROOT / "configs" / "repro" / "n6.yaml",
                              ["algorithm=edpc", "env.noise_rate=3", f"learner.{key}={value}"])  # fmt: skip
        with pytest.raises(ConfigError, match=rf"learner\.{key}: {value!r} here, None there"):
            check_record_matches(changed, record)


def test_flat_params_are_dotted_and_complete():
    flat = load_config(None).flat()
    assert flat["env.noise_rate"] == 0.0 and flat["curriculum.stage_agents"] == [3, 6, 12]
    assert all("." in k for k in flat if k not in {"name", "algorithm", "seed", "tracking_uri", "storage_path",
                                                     "results_dir", "progress_every_s"})  # fmt: skip


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("seed: 1\nseed: 2\n", "duplicate key seed"),
        ("learner:\n  hidden: 8\n  hidden: 16\n", "duplicate key learner.hidden"),
        ("learner:\n  hidden: 8\nenv:\n  n_agents: 3\nlearner:\n  batch_size: 4\n", "duplicate key learner "),
        ("curriculum: {stage_agents: [3], stage_agents: [6]}\n", "duplicate key curriculum.stage_agents"),
    ],
    ids=["top", "nested", "section", "flow"],
)
def test_duplicate_yaml_keys_are_refused_with_path_and_file(tmp_path, text, message):
    path = tmp_path / "dup.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=rf"{path}.*line \d+.*{message}"):
        load_config(path)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("learner:\n  hidden: [8\n", "line 2"),
        ("learner: {hidden: 8\n", "line 2"),
        ("seed: 1\n  bad indent: 2\n", "line 2"),
        ("seed: !!python/object:os.system ls\n", "line 1.*tag"),
        ("seed: !!python/name:os.system\n", "line 1.*tag"),
        ("name: !custom x\n", "line 1.*tag"),
        ("learner: !!binary aGVsbG8=\n", "line 1.*tag"),
        ("\tseed: 1\n", "line 1"),
    ],
    ids=["list", "flow", "indent", "python-object", "python-name", "custom-tag", "binary", "tab"],
)
def test_malformed_yaml_and_tags_name_the_file_and_line(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=rf"{path}.*{message}"):
        load_config(path)


def test_non_utf8_yaml_names_the_file(tmp_path):
    path = tmp_path / "latin1.yaml"
    path.write_bytes("name: caf\xe9\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=rf"{path}"):
        load_config(path)


@pytest.mark.parametrize(
    "item",
    ["learner.hidden=[8", "name=a: b: c", "seed=!!python/object:os.system", "learner.hidden={a: 1, a: 2}", "seed=@x",
     "name=`x", "seed=!!binary aGk="],
)  # fmt: skip
def test_bad_set_values_name_the_item(item):
    with pytest.raises(ConfigError, match=rf"--set {re.escape(item)}"):
        load_config(None, [item])


@pytest.mark.parametrize(
    ("text", "message"),
    [("1: 2\nseed: 3\n", "keys must be names"), ("learner:\n  null: 1\n  hidden: 8\n", "learner: keys must be names"),
     ("algorithm: [edpc]\n", "algorithm must be one of")],
)  # fmt: skip
def test_odd_keys_and_values_fail_as_config_errors(tmp_path, text, message):
    path = tmp_path / "odd.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_config(path)


def test_recursive_and_exploding_aliases_are_refused(tmp_path):
    path = tmp_path / "alias.yaml"
    path.write_text("learner: &l {hidden: *l}\n")
    with pytest.raises(ConfigError, match=rf"{path}, line 1.*alias refers to a node that contains it"):
        load_config(path)
    lines = ["a0: &a0 {" + ", ".join(f"k{j}: 1" for j in range(10)) + "}"]
    lines += [f"a{i}: &a{i} {{" + ", ".join(f"k{j}: *a{i - 1}" for j in range(10)) + "}" for i in range(1, 7)]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match=r"more than 100,000 values once aliases are expanded"):
        load_config(path)
    path.write_text("base: &b {hidden: 8}\nlearner: *b\n")  # a plain alias is fine (then: unknown key base)
    with pytest.raises(ConfigError, match="unknown key base"):
        load_config(path)


def test_baselines_train_one_system_per_seed_unless_asked():
    """The paper trains one MADDPG / R-MADDPG per seed: K = 1 is their default, which a user may change."""
    root = ROOT / "configs"
    for algorithm in ("maddpg", "r_maddpg"):
        assert load_config(None, [f"algorithm={algorithm}"]).evolution.population_size == 1
        assert load_config(root / "paper.yaml", [f"algorithm={algorithm}"]).evolution.population_size == 1
        asked = load_config(None, [f"algorithm={algorithm}", "evolution.population_size=3"])
        assert asked.evolution.population_size == 3  # asked for: a population of three baseline systems
        swept = load_config(None, [f"algorithm={algorithm}", "evolution.population_size=3"], check_preset=False)
        assert swept.evolution.population_size == 3  # a sweep's explicit K wins (tests/test_bad_input.py)
    assert load_config(root / "maddpg.yaml").evolution.population_size == 1
    for algorithm in ("edpc", "epc", "ra_epc", "ra_epc_mutation"):
        assert load_config(root / "paper.yaml", [f"algorithm={algorithm}"]).evolution.population_size == 3


def test_entropy_target_needs_an_entropy_bonus_to_start_from() -> None:
    with pytest.raises(ConfigError, match=r"learner\.entropy_target=0\.3 adapts beta from learner\.entropy_bonus"):
        LearnerConfig(entropy_target=0.3)
    assert LearnerConfig(entropy_target=0.3, entropy_bonus=0.03).entropy_target == 0.3


# every committed reproduction folder, with the config (and --set items) its README command makes records with
REPRO_FOLDERS = {  # folder -> (config file, {N} the last stage's agents: n6 or n12; the README command's --set)
    "repro": ("n{N}.yaml", []),
    "repro-greedy": ("n{N}_greedy.yaml", []),
    "repro-maddpg-update": ("n{N}.yaml", ["name=repro-maddpg-update"]),
    "repro-budget3x": ("n6.yaml", ["name=repro-budget3x", "curriculum.stage_episodes=[38400, 9600]"]),
}


@pytest.mark.parametrize("folder", sorted(REPRO_FOLDERS))
def test_every_committed_repro_record_matches_its_config(folder):
    """A sweep of the README's command skips each committed record instead of refusing it: a changed default
    (or a config edit) that would change what the command runs fails here, naming the field."""
    from edpc_ray.sweep import sweep_points

    records = sorted((ROOT / "results" / folder).glob("*.json"))
    assert records
    configs = {}  # config file -> as `sweep` loads it (an algorithm axis: no preset check)
    for path in records:
        stored = json.loads(path.read_text())["config"]
        name, sets = REPRO_FOLDERS[folder]
        name = name.format(N=stored["curriculum"]["stage_agents"][-1])
        config_path = ROOT / "configs" / "repro" / name
        if name not in configs:
            configs[name] = load_config(config_path, sets, check_preset=False)
        grid = {"algorithm": [stored["algorithm"]], "env.noise_rate": [stored["env"]["noise_rate"]]}
        points = sweep_points(configs[name], grid, stored["seed"] + 1, sets, config_path)
        check_record_matches(points[-1][2], path)
