"""What the controller logs to its run while stages train: curves, losses, validation, breeding, the final test."""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from mlflow.entities import Metric
from mlflow.tracking import MlflowClient

MAX_BATCH = 900  # MLflow accepts at most 1000 metrics per log_batch


class StageLogger:
    """What the controller logs, per stage and individual."""

    def __init__(self, tracking_uri: str, run_id: str, stage_agents: tuple[int, ...] | list[int]) -> None:
        """``stage_agents``: N of each stage (the ``N<n>`` of the metric keys)."""
        self.client = MlflowClient(tracking_uri)
        self.run_id = run_id
        self.stage_agents = list(stage_agents)
        self.curves: dict[int, dict[int, list[tuple[int, float, float]]]] = {}
        self.run_episodes = 0
        self.stage_offset: dict[int, int] = {}
        self.last_step: dict[str, int] = {}  # highest step logged per key: each (key, step) is logged once
        self.dtype_tag = ""  # the learner_dtype tag as last set

    def resume(self, run_episodes: int) -> None:
        """Continue a run: its step from ``run_episodes`` (the finished stages'), after the points it already has."""
        self.run_episodes = run_episodes
        for key in self.client.get_run(self.run_id).data.metrics:
            history = self.client.get_metric_history(self.run_id, key)
            self.last_step[key] = max((m.step for m in history), default=-1)

    def _log(self, metrics: list[tuple[str, float, int]]) -> None:
        now = int(time.time() * 1000)
        batch = []
        for k, v, step in metrics:
            if np.isfinite(v) and int(step) > self.last_step.get(k, -1):
                self.last_step[k] = int(step)
                batch.append(Metric(k, float(v), now, int(step)))
        for i in range(0, len(batch), MAX_BATCH):
            self.client.log_batch(self.run_id, metrics=batch[i : i + MAX_BATCH])

    def train(self, stage: int, n_agents: int, reports: list[Any]) -> None:
        offset = self.stage_offset.setdefault(stage, self.run_episodes)
        metrics: list[tuple[str, float, int]] = []
        curves = self.curves.setdefault(stage, {})
        for k, r in enumerate(reports):
            prefix = f"train/N{n_agents}/ind{k}"
            curves.setdefault(k, []).extend(r.curve)
            for episodes, noisy, true in r.curve:
                metrics += [(f"{prefix}/reward", noisy, episodes), (f"{prefix}/true_reward", true, episodes)]
            last = r.curve[-1][0]
            metrics += [
                (f"{prefix}/critic_loss", r.critic_loss, last), (f"{prefix}/actor_loss", r.actor_loss, last),
                (f"{prefix}/nature_loss", r.nature_loss, last),
                (f"perf/N{n_agents}/ind{k}/env_steps_per_s", r.env_steps_per_s, last),
                (f"perf/N{n_agents}/ind{k}/updates_per_s", r.updates_per_s, last),
            ]  # fmt: skip
            if r.repairs:  # idle agents copied over in this call (learner.idle_repair_every)
                metrics.append((f"{prefix}/idle_repairs", len(r.repairs), last))
        self._dtype_tag(reports)
        episodes_in_stage = max(r.curve[-1][0] for r in reports)
        self.run_episodes = offset + episodes_in_stage
        mean_true = float(np.mean([r.mean_true_reward for r in reports]))
        metrics += [
            ("train/true_reward", mean_true, self.run_episodes),
            ("train/n_agents", n_agents, self.run_episodes),
        ]
        self._log(metrics)

    def _dtype_tag(self, reports: list[Any]) -> None:
        """Tag ``learner_dtype``: what the updates ran in, ``learner.dtype`` as each individual's device resolved
        it (``auto`` is bf16 on CUDA and fp32 on a CPU, so the config alone does not say); ``ind0=float32
        ind1=bfloat16 ...`` where individuals resolved it differently (a cluster of GPU and CPU nodes)."""
        dtypes = [r.dtype for r in reports]
        tag = dtypes[0] if len(set(dtypes)) == 1 else " ".join(f"ind{k}={d}" for k, d in enumerate(dtypes))
        if tag and tag != self.dtype_tag:
            self.client.set_tag(self.run_id, "learner_dtype", tag)
            self.dtype_tag = tag

    def stage_end(self, stage: int) -> None:
        """A learning-curve plot of the stage (true and noisy reward per individual)."""
        curves = self.curves.get(stage)
        if not curves:
            return
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        n = self.stage_agents[stage]
        fig, ax = plt.subplots(figsize=(7, 4))
        for k, points in sorted(curves.items()):  # individual k: colour C<k>, true solid, received faint
            ep, noisy, true = (np.array(x) for x in zip(*points, strict=True))
            ax.plot(ep, true, color=f"C{k % 10}", label=f"ind {k} true")
            ax.plot(ep, noisy, color=f"C{k % 10}", alpha=0.3, linewidth=0.8, label=f"ind {k} received")
        ax.set(xlabel="episodes in stage", ylabel="mean episode reward per agent", title=f"stage {stage + 1}: N = {n}")
        ax.legend(fontsize=7)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / f"learning_curve_N{n}.png"
            fig.savefig(path, dpi=90, bbox_inches="tight")
            self.client.log_artifact(self.run_id, str(path), "plots")
        plt.close(fig)

    def breed(self, stage: int, rewards: list[np.ndarray], fits: np.ndarray, record: Any) -> None:
        """Validation of stage ``stage - 1``'s individuals and the breeding decisions for stage ``stage``."""
        metrics: list[tuple[str, float, int]] = []
        parents, children = self.stage_agents[stage - 1], self.stage_agents[stage]
        for k, r in enumerate(rewards):
            metrics.append((f"validate/N{parents}/ind{k}/fitness", fits[k], 0))
            metrics += [(f"validate/N{parents}/ind{k}/agent{i}", v, 0) for i, v in enumerate(r)]
        d = record.to_dict()
        for k, p in enumerate(d["selection"].get("probabilities") or []):
            metrics.append((f"evolution/N{children}/selection_prob/ind{k}", p, 0))
        n_mut = sum(len(slot) for child in record.replacements for slot in child)
        metrics.append((f"evolution/N{children}/mutations", n_mut, 0))
        metrics.append(("validate/mean_fitness", float(np.mean(fits)), stage))
        self._log(metrics)
        self._json(d, f"lineage_N{children}.json", "evolution")

    def idle_agents(self, stage: int, counts: dict[int, int]) -> None:
        """How many agents of individual k are idle at the end of stage ``stage`` (``Controller._idle_agents``)."""
        n = self.stage_agents[stage]
        self._log([(f"validate/N{n}/ind{k}/idle_agents", count, 0) for k, count in counts.items()])

    def _json(self, obj: Any, name: str, folder: str) -> None:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / name
            path.write_text(json.dumps(obj, indent=1))
            self.client.log_artifact(self.run_id, str(path), folder)

    def final(self, summary: dict[str, Any], best_agents: list[dict[str, np.ndarray]]) -> str:
        """Test metrics, the summary, the lineage and the best set's weights (safetensors)."""
        from safetensors.numpy import save_file

        ref = summary["reference"]
        metrics = [("test/mean_reward", summary["best_test_reward"], 0), ("test/stderr", summary["test_stderr"], 0),
                   ("test/random_reward", ref["random"], 0), ("test/scripted_reward", ref["scripted"], 0),
                   ("test/fraction_of_scripted", summary["fraction_of_scripted"], 0)]  # fmt: skip
        metrics += [(f"test/ind{k}/mean_reward", m, 0) for k, m in enumerate(summary["test_rewards"])]
        metrics += [
            (f"select/ind{k}/mean_reward", f, 0) for k, f in enumerate(summary["selection_fitness"]) if np.isfinite(f)
        ]
        self._log(metrics)
        self.client.set_tag(self.run_id, "best_individual", str(summary["best_individual"]))
        self.client.set_tag(self.run_id, "best_of", str(summary["best_of"]))
        if summary["excluded"]:
            self.client.set_tag(self.run_id, "excluded_individuals", ",".join(map(str, summary["excluded"])))
        self._json(summary, "summary.json", "")
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "best_agents.safetensors"
            tensors = {
                f"agent{i}/{k}": np.ascontiguousarray(v) for i, a in enumerate(best_agents) for k, v in a.items()
            }
            save_file(tensors, str(path), metadata={"n_agents": str(len(best_agents))})
            self.client.log_artifact(self.run_id, str(path), "model")
        return f"{self.client.get_run(self.run_id).info.artifact_uri}/model/best_agents.safetensors"
