"""The driver of a run: Ray start or attach, the checks before anything starts, and ``run_training``.

``main`` (the command line) and ``sweep`` (a Tune trial) both run training through ``run_training``; nothing
here parses arguments. The checks that need no Ray (run id, storage, replay memory, tracking server) run before
Ray starts and before an MLflow run is made; the resource checks and the autoscaler wait run on the cluster. The
CPU share of an individual is ``actors.cpu_share`` (the one formula, also a sweep trial's).
"""

from __future__ import annotations

import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import ray
from ray.autoscaler import sdk as autoscaler

from edpc_ray.actors import EDPCController, individual_cpus
from edpc_ray.config import ConfigError, RunConfig
from edpc_ray.controller import RECORD, RunSummary
from edpc_ray.replay import check_memory, replay_nbytes
from edpc_ray.results import check_record_matches, existing_record, git_commit, write_record
from edpc_ray.storage import Storage, StorageError
from edpc_ray.tracking import (
    check_tracking_server,
    finish_run,
    reopen_run,
    resolve_tracking_uri,
    start_run,
)

RUN_ID = re.compile(r"[A-Za-z0-9_\-][A-Za-z0-9_.\-]*")  # one folder name below storage_path/name


def init_ray(num_cpus: int | None = None) -> bool:
    """Connect or start Ray; returns whether this call started it (and so must shut it down)."""
    if ray.is_initialized():
        return False
    if os.environ.get("RAY_ADDRESS"):
        ray.init()  # under `ray job submit`: connect, no resource arguments
    else:
        ray.init(address="local", num_cpus=num_cpus, include_dashboard=False)
    return True


def shutdown_ray() -> None:
    """The end of a Ray this process started (``init_ray`` returned True)."""
    ray.shutdown()


def check_resources(config: RunConfig) -> None:
    """Fail before any actor starts when the population cannot be placed."""
    total = ray.cluster_resources().get("CPU", 0.0)
    need = individual_cpus(config) * config.evolution.population_size
    if need > total + 1e-9:
        raise ConfigError(
            f"individual.num_cpus x evolution.population_size = {need:g} CPUs, but the cluster has {total:g}; "
            "lower individual.num_cpus (0 = auto split) or the population size"
        )
    if config.individual.device.startswith("cuda") and ray.cluster_resources().get("GPU", 0.0) < 1:
        raise ConfigError("individual.device is cuda but the Ray cluster has no GPU")


def check_replay_memory(config: RunConfig) -> None:
    """Fail before Ray starts when the individuals' replays cannot fit this machine's free memory.

    Checked for a local Ray on the CPU, where all K individuals share this machine; on a cluster or a GPU each
    individual's ``Replay`` checks its own node's memory before it allocates.
    """
    if os.environ.get("RAY_ADDRESS") or config.individual.device != "cpu":
        return
    cap, k = config.learner.replay_capacity, config.evolution.population_size
    n = max(n for n, _ in config.curriculum.stages)
    per = max(replay_nbytes(cap, m, config.env.with_agents(m).foods) for m, _ in config.curriculum.stages)
    what = f"learner.replay_capacity={cap:,} for {k} individuals (evolution.population_size) of up to {n} agents"
    check_memory(k * per, what)


def check_run_id(resume: str) -> None:
    """``--resume`` names one run folder: not empty, no path separators, not '.' or '..'."""
    if not RUN_ID.fullmatch(resume) or resume.strip(".") == "":
        raise ConfigError(
            f"--resume needs the id of a run (its folder under storage_path/name: letters, digits, '_', '-', '.'), "
            f"got {resume!r}"
        )


def resume_point(config: RunConfig, resume: str) -> tuple[Storage, dict[str, Any]]:
    """The folder and the checked ``controller.json`` record of the run ``--resume`` names."""
    check_run_id(resume)
    storage = Storage(config.storage_path).child(config.name, resume)
    where = storage.uri_of(RECORD)
    if not storage.exists(RECORD):
        raise ConfigError(f"--resume {resume}: no checkpoint at {where} (set name= and storage_path= of the run)")
    record = storage.load_json(RECORD)
    problem = _record_problem(record, len(config.curriculum.stages))
    if problem:
        raise StorageError(f"{where}: not a controller record: {problem}")
    return storage, record


def _record_problem(record: Any, n_stages: int) -> str | None:
    """What is wrong with a ``controller.json`` record (None if it is one a run can resume from)."""
    if not isinstance(record, dict):
        return f"expected a JSON object, got {type(record).__name__}"
    if not isinstance(record.get("run_id"), str) or not RUN_ID.fullmatch(record["run_id"]):
        return f"run_id must be the run's id, got {record.get('run_id')!r}"
    for key in ("lineage", "validation"):
        if not isinstance(record.get(key), list):
            return f"{key} must be a list, got {record.get(key)!r}"
    done = record.get("finished_stages")
    if not isinstance(done, list) or done != list(range(len(done))) or len(done) > n_stages:
        return f"finished_stages must be [0, 1, ...] for at most {n_stages} stages, got {done!r}"
    return None


def _check_writable(storage: Storage) -> None:
    try:
        storage.check_writable()
    except OSError as err:
        raise ConfigError(f"storage_path: {storage.uri} is not writable ({err})") from err


def check_storage(
    config: RunConfig, resume: str | None = None, tracking_uri: str = ""
) -> tuple[Storage, dict[str, Any] | None]:
    """Fail before Ray starts and before an MLflow run is made when the checkpoints cannot be written or, for
    ``--resume``, read: the run id, the run's ``controller.json`` and each individual's last stage checkpoint.

    Returns the folder the run's checkpoints go under (the experiment's for a new run, the run's own for a resume)
    and, for a resume, the run's record. A resume refused once its run folder is found marks its MLflow run
    FAILED: it exists, and its driver is gone (else it would not be resumed).
    """
    root = Storage(config.storage_path).child(config.name)
    if resume is None:  # "" is refused below, not taken for "no resume"
        _check_writable(root)
        return root, None
    check_run_id(resume)
    storage = root.child(resume)
    if not storage.exists(RECORD):  # no run folder: nothing to mark
        raise ConfigError(f"--resume {resume}: no checkpoint at {storage.uri_of(RECORD)} "
                          "(set name= and storage_path= of the run)")  # fmt: skip
    try:
        storage, record = resume_point(config, resume)  # read once, its fields checked
        last_index = len(record["finished_stages"]) - 1  # 0-based: its checkpoints are stage_<index>.pt
        for k in range(config.evolution.population_size) if last_index >= 0 else ():
            name = f"individual_{k}/stage_{last_index}.pt"
            try:
                storage.load_torch(name)
            except Exception as err:  # CheckpointError, and whatever else torch.load raises
                raise ConfigError(f"--resume {resume}: {storage.uri}/{name} is unreadable ({err})") from err
        _check_writable(storage)
    except (ConfigError, StorageError) as err:
        if tracking_uri:  # the folder's name is the MLflow run id
            end_run(tracking_uri, resume, "FAILED", err)
        raise
    return storage, record


def end_run(tracking_uri: str, run_id: str, status: str, err: BaseException | None = None) -> None:
    """Mark the MLflow run ended; a failure to do so is printed, never raised over the run's own error."""
    try:
        finish_run(tracking_uri, run_id, status, reason=f"{type(err).__name__}: {err}" if err else "")
    except Exception as mark_err:
        print(f"[edpc] warning: could not mark MLflow run {run_id} {status}: {mark_err}", file=sys.stderr, flush=True)


def exit_on_sigterm() -> None:
    """SIGTERM (``kill``, ``ray job stop``, a pod deletion) exits through the ``finally`` blocks: the MLflow run is
    marked KILLED and a local Ray is shut down (Python's default would end the process on the spot)."""

    def handler(signum: int, frame: Any) -> None:
        raise SystemExit(128 + signum)

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, handler)


def check_before_ray(config: RunConfig) -> None:
    """Mistakes found before Ray starts: CUDA asked for where a local Ray would have none, an unreachable tracking
    server (a short connect timeout instead of MLflow's minutes of retries)."""
    if config.individual.device.startswith("cuda") and not os.environ.get("RAY_ADDRESS"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(
                f"individual.device={config.individual.device} but torch sees no CUDA device here (torch "
                f"{torch.__version__}, CUDA build: {torch.version.cuda or 'no'}); use individual.device=cpu, or "
                "submit to a cluster with GPU nodes (RAY_ADDRESS)"
            )
    check_tracking_server(resolve_tracking_uri(config.tracking_uri))


def needed_cpus(config: RunConfig, total: float) -> float:
    """CPUs the population needs on a cluster of ``total`` CPUs: K x individual.num_cpus, or with the auto split
    (0) K x 1 on a cluster that has no CPU yet (a 0-CPU head waiting for its autoscaler), else what fits."""
    k = config.evolution.population_size
    if config.individual.num_cpus > 0:
        return k * config.individual.num_cpus
    return float(k) if total <= 0 else 0.0


def wait_for_resources(config: RunConfig, timeout_s: float, poll_s: float = 5.0) -> bool:
    """On a cluster that can grow (an autoscaler: KubeRay with ``minReplicas: 0``, a 0-CPU head), ask for the
    population's CPUs (``ray.autoscaler.sdk.request_resources``) and wait up to ``timeout_s`` for them to join.

    The request stays until ``release_resources`` (the autoscaler keeps those nodes while it stands). A cluster
    without an autoscaler ends in a ``ConfigError`` after ``timeout_s``; ``timeout_s = 0`` leaves the refusal to
    ``check_resources``. Returns whether a request was made.
    """
    total = ray.cluster_resources().get("CPU", 0.0)
    need = needed_cpus(config, total)
    if need <= total + 1e-9 or timeout_s <= 0:
        return False
    k = config.evolution.population_size
    share = need / k
    autoscaler.request_resources(bundles=[{"CPU": share}] * k)
    print(f"[edpc] the cluster has {total:g} CPUs, the run needs {need:g} ({k} individuals x {share:g}): asked the "
          f"autoscaler for them, waiting up to {timeout_s:.0f} s", flush=True)  # fmt: skip
    deadline = time.monotonic() + timeout_s
    while True:
        time.sleep(poll_s)
        total = ray.cluster_resources().get("CPU", 0.0)
        if need <= total + 1e-9:
            print(f"[edpc] the cluster has {total:g} CPUs now: starting", flush=True)
            return True
        if time.monotonic() >= deadline:
            raise ConfigError(
                f"the cluster still has {total:g} of the {need:g} CPUs the run needs after {timeout_s:.0f} s of "
                "waiting for an autoscaler; add worker nodes, lower individual.num_cpus or the population size, "
                "or wait longer (--resource-timeout)"
            )
        print(f"[edpc] waiting for CPUs: {total:g} of {need:g}, "
              f"{max(0.0, deadline - time.monotonic()):.0f} s left", flush=True)  # fmt: skip


def release_resources() -> None:
    """Withdraw this driver's standing autoscaler request (a no-op where none was made)."""
    if ray.is_initialized():
        autoscaler.request_resources(bundles=[])


def run_training(
    config: RunConfig,
    *,
    resume: str | None = None,
    tags: dict[str, str] | None = None,
    on_start: Callable[[str, str], None] | None = None,
) -> RunSummary:
    """One run on the current Ray cluster (initialise Ray first). Returns the controller's summary.

    Once the MLflow run exists every way out marks it: FINISHED, KILLED (Ctrl-C, SIGTERM) or FAILED. ``tags``: more
    MLflow tags of a new run (a sweep's child run); ``on_start(run_id, storage_uri)`` is called once the run exists,
    before training (a Tune trial watches the checkpoints there).
    """
    tracking_uri = resolve_tracking_uri(config.tracking_uri)
    commit = git_commit()  # the code this run's processes import; its record names it
    storage, record = check_storage(config, resume, tracking_uri)
    check_resources(config)
    if record is not None:
        run_id = record["run_id"]
        reopen_run(tracking_uri, run_id)
    else:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        run_name = f"{config.algorithm}-sigma{config.env.noise_rate:g}-seed{config.seed}-{stamp}"
        run_id = start_run(config, tracking_uri, run_name, tags)
        storage = storage.child(run_id)
    try:
        if record is None:
            storage.save_json("config.json", config.to_dict())
        print(f"[edpc] run {run_id}: checkpoints in {storage.uri}; MLflow at {tracking_uri}", flush=True)
        if on_start is not None:
            on_start(run_id, storage.uri)
        controller = EDPCController.remote(config.to_dict(), storage.uri, run_id, tracking_uri)
        try:
            summary = ray.get(controller.run.remote(resume=record is not None))
        finally:
            ray.kill(controller)
    except (KeyboardInterrupt, SystemExit) as err:
        end_run(tracking_uri, run_id, "KILLED", err)
        raise
    except BaseException as err:
        end_run(tracking_uri, run_id, "FAILED", err)
        raise
    end_run(tracking_uri, run_id, "FINISHED")
    summary = summary.replace(run_id=run_id, tracking_uri=tracking_uri, run_dir=storage.uri)
    return record_result(config, summary, commit)


def record_result(config: RunConfig, summary: RunSummary, commit: dict[str, Any] | None = None) -> RunSummary:
    """After a successful run: its results record (``results_dir``; off when empty), named in the summary;
    ``commit`` is ``git_commit()`` at the run's start."""
    path = write_record(config, summary.to_dict(), commit)
    if path is None:
        return summary
    print(f"[edpc] results record: {path}", flush=True)
    return summary.replace(record=str(path))


def skip_recorded(config: RunConfig) -> bool:
    """Whether this run's results record exists already (then the run is skipped, and this says so); a record
    made with other settings is a ``ConfigError``."""
    path = existing_record(config)
    if path is not None:
        check_record_matches(config, path)
        print(f"[edpc] skip {config.algorithm} sigma={config.env.noise_rate:g} seed={config.seed}: its record "
              f"exists at {path} (delete it to run again)", flush=True)  # fmt: skip
    return path is not None
