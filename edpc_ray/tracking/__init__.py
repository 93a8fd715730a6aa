"""MLflow tracking; the only package that imports mlflow (``uri``: where the store is; ``runs``: the run lifecycle;
``stage``: what the controller logs while stages train).

The driver resolves the tracking URI once (absolute), creates the experiment (absolute artifact location, marked
as model training for the UI) and the run, and logs the resolved config; the controller actor alone writes the
stage metrics and artifacts to that run. A sweep has a parent run (tag ``sweep``) with one child run per trial.
Metric keys carry the stage's game size N: ``train/N<n>/ind<k>/{true_reward,reward,critic_loss,...}`` (step =
episodes in the stage), ``train/true_reward`` (step = episodes in the run, mean over individuals),
``validate/N<n>/ind<k>/...`` (the N-agent population at its stage's end), ``evolution/N<n>/...`` (the breeding of
the N-agent stage), ``test/mean_reward`` (the chosen set, plottable against the ``env.noise_rate`` param).

After ``--resume`` the run-level step continues: stage s starts at the episodes of the finished stages (kept in
``controller.json``). The stage a crash interrupted is re-trained from the last stage checkpoint, and a (key, step)
is logged once: a point at or below the highest step a key already has in the run is dropped (the first write
wins). The crashed attempt's partial curve stays and the re-trained stage adds the steps beyond it; with the same
seeds and checkpoint the re-trained points repeat the dropped ones.
"""

from __future__ import annotations

import os

os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")  # before anything imports mlflow

from edpc_ray.tracking.runs import (
    AGENT_SET_ARTIFACT,
    EXPERIMENT_KIND,
    FAILURE_TAG,
    SWEEP_PARENT_TAG,
    UNUSED,
    download_agent_set,
    find_sweep_run,
    finish_run,
    finished_runs,
    log_file,
    reopen_run,
    run_params,
    start_run,
    start_sweep_run,
    ui_link,
)
from edpc_ray.tracking.stage import MAX_BATCH, StageLogger
from edpc_ray.tracking.uri import check_tracking_server, resolve_tracking_uri

__all__ = [
    "AGENT_SET_ARTIFACT", "EXPERIMENT_KIND", "FAILURE_TAG", "MAX_BATCH", "SWEEP_PARENT_TAG", "UNUSED", "StageLogger",
    "check_tracking_server", "download_agent_set", "find_sweep_run", "finish_run", "finished_runs", "log_file",
    "reopen_run", "resolve_tracking_uri", "run_params", "start_run", "start_sweep_run", "ui_link",
]  # fmt: skip
