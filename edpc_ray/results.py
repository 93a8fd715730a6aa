"""Run records: one small JSON file per finished run, the committed source of the reproduction's tables.

A record holds what the report needs and nothing that lives on one machine: the config, the git commit, the
algorithm, sigma, final N, seed and K, the test reward with its standard error over T_o noise-free episodes and the
random / scripted references on the same test games, validation and lineage per stage, and the learning curve.
Records live in ``<results_dir>/<name>/`` and are named from (algorithm, sigma, N, seed), so a sweep that finds a
record skips the run: a table fills up over several days and machines. No Ray, no MLflow here.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import time
from pathlib import Path
from typing import Any

from edpc_ray.config import RunConfig

SCHEMA = 1
ZERO_SHOT_SCHEMA = "edpc_ray.zero_shot/1"  # evaluate --record files in <results>/<name>/zero_shot/
REPO = Path(__file__).resolve().parent.parent


def record_name(algorithm: str, noise_rate: float, n_agents: int, seed: int) -> str:
    """``edpc-sigma3-N12-seed0.json``: deterministic from what identifies a cell's sample."""
    return f"{algorithm}-sigma{noise_rate:g}-N{n_agents}-seed{seed}.json"


def record_dir(config: RunConfig) -> Path | None:
    """``<results_dir>/<name>`` (relative paths against the working directory), or None when records are off."""
    return Path(config.results_dir) / config.name if config.results_dir else None


def record_path(config: RunConfig) -> Path | None:
    folder = record_dir(config)
    if folder is None:
        return None
    n_final = config.curriculum.stages[-1][0]
    return folder / record_name(config.algorithm, config.env.noise_rate, n_final, config.seed)


def existing_record(config: RunConfig) -> Path | None:
    """The path of this run's record if it exists already (the run is then skipped), else None."""
    path = record_path(config)
    return path if path is not None and path.is_file() else None


SCIENCE_SECTIONS = ("algorithm", "seed", "env", "learner", "evolution", "curriculum")  # what changes the result
# What a run made before a field existed ran as, where the field's default has changed since (the first default of
# a new field is the behaviour from before it; a later change of default goes here, so old records keep matching
# the configs that pin the old behaviour and stop matching the ones that do not).
BEFORE_FIELD = {
    "learner.actor_gradient": "gumbel",  # MADDPG's actor; "greedy" is the default since 2026-12-19
    "learner.bootstrap": "policy",  # MADDPG's critic target; "greedy" since 2026-12-19
    "learner.entity_embed_critic": True,  # every network embedded entities; False since 2026-12-19
    "learner.exploration_epsilon": 0.0,  # Gumbel exploration alone; 0.1 since 2026-12-22
    "learner.idle_repair_every": 0,  # no copies within a set; 1000 since 2026-12-22
}


def _flat(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items() for k, v in _flat(sub, f"{prefix}{key}.").items()}
    return {prefix[:-1]: list(tree) if isinstance(tree, tuple) else tree}


def config_differences(config: RunConfig, record: dict[str, Any]) -> list[str]:
    """Dotted fields (of those that change a result) where ``config`` and the record's config differ."""
    ours = _flat({k: v for k, v in config.to_dict().items() if k in SCIENCE_SECTIONS})
    theirs = _flat({k: v for k, v in record.get("config", {}).items() if k in SCIENCE_SECTIONS})
    # a field added to the code after the record was made ran as the behaviour from before it existed: its first
    # default, or BEFORE_FIELD's value where that default has changed since
    defaults = {**_flat({k: v for k, v in type(config)().to_dict().items() if k in SCIENCE_SECTIONS}), **BEFORE_FIELD}
    theirs = {**{k: v for k, v in defaults.items() if k not in theirs and k in ours}, **theirs}
    return sorted(k for k in ours.keys() | theirs.keys() if ours.get(k) != theirs.get(k))


def check_record_matches(config: RunConfig, path: Path) -> dict[str, Any]:
    """The record at ``path``; ``ConfigError`` when it was made with another schedule or settings (a skip would
    then keep a result that is not this config's)."""
    from edpc_ray.config import ConfigError

    record = json.loads(path.read_text())
    diff = config_differences(config, record)
    if diff:
        ours, theirs = _flat(config.to_dict()), _flat(record.get("config", {}))
        shown = ", ".join(f"{k}: {ours.get(k)!r} here, {theirs.get(k)!r} there" for k in diff[:4])
        raise ConfigError(
            f"{path} was made with other settings ({shown}{', ...' if len(diff) > 4 else ''}); "
            "delete it to run this config, or use another name / results_dir"
        )
    return record


def git_commit(repo: Path = REPO) -> dict[str, Any] | None:
    """The code's commit and whether the work tree differed from it; None outside a git checkout."""
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True, timeout=10)
        if sha.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo, capture_output=True, text=True,
            timeout=10,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return {"sha": sha.stdout.strip(), "dirty": bool(dirty.stdout.strip())}


def _finite(tree: Any) -> Any:
    """Non-finite floats as None: records are strict JSON (readable by any tool)."""
    if isinstance(tree, dict):
        return {k: _finite(v) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return [_finite(v) for v in tree]
    if isinstance(tree, float) and not math.isfinite(tree):
        return None
    return tree


def build_record(config: RunConfig, summary: dict[str, Any], commit: dict[str, Any] | None) -> dict[str, Any]:
    """The record of one finished run from its config and the controller's summary (``Controller._final_test``)."""
    stages = config.curriculum.stages
    validation = summary.get("validation", [])  # boundary s (s >= 1): stage s-1's population, per agent
    lineage = summary.get("lineage", [])
    per_stage = []
    for s, (n_agents, episodes) in enumerate(stages):
        after = validation[s] if s < len(validation) else summary.get("selection_rewards")
        per_stage.append({
            "stage": s, "n_agents": n_agents, "episodes": episodes,
            "lineage": lineage[s] if s < len(lineage) else None,  # how this stage's population was bred
            "validation": after,  # per individual, per agent: the T_m episodes at the end of this stage
        })  # fmt: skip
    ev = config.evolution
    record = {
        "schema": SCHEMA,
        "name": config.name,
        "algorithm": config.algorithm,
        "noise_rate": config.env.noise_rate,
        "n_agents": stages[-1][0],
        "seed": config.seed,
        "best_of": summary["best_of"],
        "commit": commit,
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "run_id": summary.get("run_id"),
        "test": {
            "reward": summary["best_test_reward"],  # mean per-agent episode reward of the chosen set, noise-free
            "stderr": summary["test_stderr"],  # over the T_o episodes
            "episodes": ev.test_episodes,
            "individual_rewards": summary["test_rewards"],
            "best_individual": summary["best_individual"],
            "excluded": summary.get("excluded", []),
        },
        "reference": summary["reference"],
        "fraction_of_scripted": summary["fraction_of_scripted"],
        "selection": {
            "episodes": ev.validation_episodes,
            "rewards": ev.validation_rewards,
            "fitness": summary["selection_fitness"],
        },
        "stages": per_stage,
        "curves": summary.get("curves", []),
        "config": config.to_dict(),
    }
    return _finite(record)


def _is_leaf(value: Any) -> bool:
    return value is None or isinstance(value, bool | int | float | str)


def dumps(data: Any, indent: str = "") -> str:
    """JSON with one key per line, but a list of numbers (or of lists of numbers: a curve) and a short flat dict on
    one line, so that a record stays small and readable. Deterministic; strict JSON (no NaN)."""
    if isinstance(data, list) and all(_is_leaf(v) or (isinstance(v, list) and all(map(_is_leaf, v))) for v in data):
        return json.dumps(data, separators=(", ", ": "), allow_nan=False)
    if isinstance(data, dict) and all(
        _is_leaf(v) or (isinstance(v, list) and all(map(_is_leaf, v))) for v in data.values()
    ):
        line = json.dumps(data, separators=(", ", ": "), allow_nan=False)
        if len(line) <= 100:  # a lineage origin, a mutation: one line
            return line
    inner = indent + " "
    if isinstance(data, dict) and data:
        items = [f"{inner}{json.dumps(str(k))}: {dumps(v, inner)}" for k, v in data.items()]
        return "{\n" + ",\n".join(items) + "\n" + indent + "}"
    if isinstance(data, list):
        return "[\n" + ",\n".join(inner + dumps(v, inner) for v in data) + "\n" + indent + "]"
    return json.dumps(data, allow_nan=False)


def write_json_atomic(path: Path, data: dict[str, Any]) -> Path:
    """Write ``data`` to ``path`` so that a reader sees the old file or the whole new one, never a part."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w") as f:
        f.write(dumps(data) + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def run_commit(start: dict[str, Any] | None, end: dict[str, Any] | None) -> dict[str, Any] | None:
    """The commit a run's record names: the checkout's when the run started (its processes imported that code);
    marked dirty, with the later commit as ``end_sha``, when the checkout changed while it ran."""
    if start is None or end is None or start == end:
        return start
    return {**start, "dirty": True, "end_sha": end["sha"]}


def write_record(config: RunConfig, summary: dict[str, Any], commit: dict[str, Any] | None = None) -> Path | None:
    """Write the run's record (driver side, after a successful run); None when ``results_dir`` is off.
    ``commit``: ``git_commit()`` at the run's start (default: now)."""
    path = record_path(config)
    if path is None:
        return None
    now = git_commit()
    return write_json_atomic(path, build_record(config, summary, run_commit(commit or now, now)))


def load_records(folder: str | Path) -> list[dict[str, Any]]:
    """Every record in ``folder`` (not its subfolders), sorted by file name; other JSON files are ignored."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"no results folder at {folder}")
    records = []
    for path in sorted(folder.glob("*.json")):
        data = json.loads(path.read_text())
        if isinstance(data, dict) and data.get("schema") == SCHEMA and "test" in data:
            records.append(data)
    return records
