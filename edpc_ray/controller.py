"""Algorithm 1 (EDPC) as plain code, run by the ``EDPCController`` actor.

The controller decides (validation gathering, selection, mutation, merge, the final test) and the individual
actors train. Decisions are made in individual order from streams derived from the root seed (never in
completion order), so the same config and seed give the same lineage. Every stage boundary is a checkpoint:
each individual's agents in ``stage_<s>.pt`` and the controller's record in ``controller.json`` (written last,
the commit point), from which ``--resume`` continues at the next stage.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import ray

from edpc_ray.config import RunConfig
from edpc_ray.evolution import NonFiniteError, breed, choose_output, fitness
from edpc_ray.seeding import derive_seed, numpy_rng
from edpc_ray.storage import Storage
from edpc_ray.tracking import StageLogger

PROGRESS_CHUNKS = 10  # train calls per stage and individual: progress lines and crash-loss granularity
CURVE_POINTS = 100  # learning-curve points kept per stage and individual (results records stay small)


def individual_cpus(config: RunConfig) -> float:
    """Ray CPUs per individual: the config's share, or (0 = auto) an equal split of the cluster, at most 1."""
    if config.individual.num_cpus > 0:
        return config.individual.num_cpus
    total = ray.cluster_resources().get("CPU", 1.0)
    return math.floor(min(1.0, total / config.evolution.population_size) * 100) / 100


def _stderr(values: np.ndarray) -> float:
    """Standard error of the mean of per-episode values (nan for fewer than two)."""
    return float(np.std(values, ddof=1) / math.sqrt(values.size)) if values.size > 1 else float("nan")


def compress_curve(points: list[tuple[int, float, float]], max_points: int = CURVE_POINTS) -> list[list[float]]:
    """A stage's learning curve in at most ``max_points`` points: contiguous groups of training rounds, each
    (episodes at the group's end, mean true reward, mean received reward), rounded to 3 decimals.

    Args:
        points: (episodes so far in the stage, received, true) per training round (``TrainReport.curve``).
    """
    if not points:
        return []
    groups = np.array_split(np.asarray(points, dtype=np.float64), min(max_points, len(points)))
    return [[int(g[-1, 0]), round(float(g[:, 2].mean()), 3), round(float(g[:, 1].mean()), 3)] for g in groups]


def _fmt_eta(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


class Controller:
    def __init__(self, config: RunConfig, storage_uri: str, run_id: str | None, tracking_uri: str) -> None:
        from edpc_ray.actors import IndividualActor

        self.config = config
        self.storage = Storage(storage_uri)
        self.stages = config.curriculum.stages
        self.log = StageLogger(tracking_uri, run_id, [n for n, _ in self.stages]) if run_id else None
        k = config.evolution.population_size
        options: dict[str, Any] = {"num_cpus": individual_cpus(config)}
        if config.individual.device.startswith("cuda"):
            options["num_gpus"] = 1.0 / k
        prefix = run_id or self.storage.uri
        self.actors = [  # named, so that an operator (or a test) can find an individual: ray.get_actor(name)
            IndividualActor.options(name=f"{prefix}/individual_{i}", **options).remote(config.to_dict(), storage_uri, i)
            for i in range(k)
        ]
        self.record: dict[str, Any] = {
            "finished_stages": [],
            "lineage": [],
            "validation": [],
            "run_id": run_id,
            "curves": [],
        }

    def say(self, text: str) -> None:
        print(f"[edpc] {text}", flush=True)

    def run(self, resume: bool = False) -> dict[str, Any]:
        first = 0
        if resume and self.storage.exists("controller.json"):
            self.record = self.storage.load_json("controller.json")
            done = len(self.record["finished_stages"])
            first = done
            if self.log:
                self.log.resume(self._finished_episodes())
            if done:
                ray.get([a.restore.remote(f"stage_{done - 1}.pt") for a in self.actors])
                self.say(f"resuming after stage {done}/{len(self.stages)}")
        nodes = ray.get([a.node.remote() for a in self.actors])
        self.record["nodes"] = [n for n, _ in nodes]
        for s in range(first, len(self.stages)):
            self._stage(s)
        return self._final_test()

    def _stage(self, s: int) -> None:
        n_agents, episodes = self.stages[s]
        c = self.config
        seeds = [derive_seed(c.seed, "individual", s, k) for k in range(len(self.actors))]
        if s == 0:
            ray.get([a.start_stage.remote(0, n_agents, seed) for a, seed in zip(self.actors, seeds, strict=True)])
            self.record["lineage"].append(None)
        else:
            self._breed(s, seeds)
        trained = self._train(s, n_agents, episodes)
        if self.log:
            self.log.stage_end(s)
        ray.get([a.checkpoint.remote(f"stage_{s}.pt") for a in self.actors])
        self.record["finished_stages"].append(s)
        self.record.setdefault("stage_episodes", []).append(trained)  # where the run's metric step resumes
        self.storage.save_json("controller.json", self.record)  # commit point of the stage
        self.say(f"stage {s + 1}/{len(self.stages)} finished and checkpointed")

    def _finished_episodes(self) -> int:
        """Episodes of the finished stages: recorded, or (a record from before the count) as configured."""
        if "stage_episodes" in self.record:
            return sum(self.record["stage_episodes"])
        b = self.config.individual.n_envs
        return sum(math.ceil(self.stages[s][1] / b) * b for s in self.record["finished_stages"])

    def _train(self, s: int, n_agents: int, episodes: int) -> int:
        """Train every individual for ``episodes`` (whole rounds of games); returns the episodes trained."""
        c = self.config
        chunk = max(
            c.individual.n_envs,
            math.ceil(episodes / PROGRESS_CHUNKS / c.individual.n_envs) * c.individual.n_envs,
        )
        done, start = 0, time.perf_counter()
        last_print = -math.inf
        rounds: list[list[tuple[int, float, float]]] = [[] for _ in self.actors]
        while done < episodes:
            step = min(chunk, episodes - done)
            reports = ray.get([a.train.remote(step) for a in self.actors])  # individual order
            done += max(r.episodes for r in reports)
            for curve, r in zip(rounds, reports, strict=True):
                curve.extend(r.curve)
            elapsed = time.perf_counter() - start
            if self.log:
                self.log.train(s, n_agents, reports)
            if time.perf_counter() - last_print >= c.progress_every_s or done >= episodes:
                last_print = time.perf_counter()
                eta = elapsed / done * (episodes - done)
                for k, r in enumerate(reports):
                    self.say(
                        f"stage {s + 1}/{len(self.stages)} N={n_agents} ind {k}: {done}/{episodes} episodes  "
                        f"reward noisy {r.mean_reward:8.2f} true {r.mean_true_reward:8.2f}  "
                        f"{r.env_steps_per_s:7.0f} steps/s {r.updates_per_s:5.1f} upd/s  ETA {_fmt_eta(eta)}"
                    )
        self.record.setdefault("curves", []).append({  # noise-free training reward against episodes (Fig. 3)
            "stage": s, "n_agents": n_agents, "episodes": done, "wall_s": round(time.perf_counter() - start, 1),
            "individuals": [compress_curve(curve) for curve in rounds],
        })  # fmt: skip
        return done

    def _breed(self, s: int, seeds: list[int]) -> None:
        """Algorithm 1 lines 4-14: validate, select, mutate, merge, ship the agents actor to actor."""
        c, ev = self.config, self.config.evolution
        rewards = ray.get(
            [a.validate.remote(ev.validation_episodes, ev.validation_rewards) for a in self.actors]
        )  # fmt: skip
        diverged = [k for k, r in enumerate(rewards) if not np.all(np.isfinite(r))]
        if diverged:  # never breed from NaN: eq. 16 and Alg. 2 are undefined there
            raise NonFiniteError(
                f"stage {s}: individuals {diverged} have non-finite validation rewards "
                f"{[np.asarray(rewards[k]).tolist() for k in diverged]} (diverged training); the run stops here, "
                f"its last finished stage ({s}) stays checkpointed"
            )
        fits = np.array([fitness(r) for r in rewards])
        lineage, record = breed(
            fits, rewards, method=ev.parent_selection, mutate=ev.mutation, mutation_prob=ev.mutation_prob,
            alpha=ev.selection_alpha, top_n=ev.top_n, form=ev.selection_form, rng=numpy_rng(c.seed, "breed", s),
            pairing=ev.pairing,
        )  # fmt: skip
        self.record["validation"].append([r.tolist() for r in rewards])
        self.record["lineage"].append(record.to_dict())
        if self.log:
            self.log.breed(s, rewards, fits, record)
        for k, (f, r) in enumerate(zip(fits, rewards, strict=True)):
            self.say(f"stage {s}: validation ind {k}: fitness {f:.2f}  agents {np.round(r, 2).tolist()}")
        self.say(f"stage {s + 1}: lineage " + "; ".join(
            f"child {k} <- " + " ".join(f"{o.parent}.{o.agent}" for o in child) for k, child in enumerate(lineage)
        ))  # fmt: skip
        # Ask for every needed agent before any actor switches to its child set (calls run in submission order).
        needed = sorted({(o.parent, o.agent) for child in lineage for o in child})
        refs = {key: self.actors[key[0]].agent_weights.remote(key[1]) for key in needed}
        n_agents = self.stages[s][0]
        ray.get([
            a.start_stage.remote(s, n_agents, seed, *[refs[(o.parent, o.agent)] for o in child])
            for a, seed, child in zip(self.actors, seeds, lineage, strict=True)
        ])  # fmt: skip

    def _final_test(self) -> dict[str, Any]:
        """Algorithm 1 lines 17-19, without selection bias: choose the set on validation episodes, then report
        its test reward from T_o noise-free episodes on seeds that did not choose it.

        Choosing: T_m episodes (``evolution.validation_rewards``, as the stage boundaries) on a seed of its own;
        individuals with non-finite rewards or weights are excluded (all excluded: ``NonFiniteError``). Testing:
        every individual, and the random and scripted references at the same N, on the same T_o test games.
        """
        ev, k = self.config.evolution, len(self.actors)
        select_seed, seed = derive_seed(self.config.seed, "select"), derive_seed(self.config.seed, "test")
        selection = ray.get(
            [a.validate.remote(ev.validation_episodes, ev.validation_rewards, select_seed) for a in self.actors]
        )
        finite = ray.get([a.weights_finite.remote() for a in self.actors])
        choice = choose_output(selection, finite)
        episodes = ray.get([a.episode_rewards.remote(ev.test_episodes, "true", seed) for a in self.actors])
        random, scripted = (
            float(np.mean(r)) for r in ray.get(
                [self.actors[0].validate.remote(ev.test_episodes, "true", seed, p) for p in ("random", "scripted")]
            )
        )  # fmt: skip
        rewards = [e.mean(0) for e in episodes]  # (N,) per individual
        means = [float(np.mean(r)) for r in rewards]
        best = choice.best
        if not np.isfinite(means[best]):
            raise NonFiniteError(f"the chosen individual {best} has a non-finite test reward {means[best]}")
        best_agents = ray.get(self.actors[best].all_agent_weights.remote())
        fraction = (means[best] - random) / (scripted - random) if scripted != random else float("nan")
        summary = {
            "test_rewards": means,
            "test_agent_rewards": [r.tolist() for r in rewards],
            "test_stderr": _stderr(episodes[best].mean(1)),
            "selection_rewards": [r.tolist() for r in selection],
            "selection_fitness": list(choice.fitnesses),
            "excluded": list(choice.excluded),
            "validation": self.record["validation"],
            "best_individual": best,
            "best_of": k,
            "best_test_reward": means[best],
            "reference": {"random": random, "scripted": scripted},
            "fraction_of_scripted": fraction,
            "n_agents": self.stages[-1][0],
            "storage": self.storage.uri,
            "nodes": self.record.get("nodes", []),
            "pids": [pid for _, pid in ray.get([a.node.remote() for a in self.actors])],
            "lineage": self.record["lineage"],
            "curves": self.record.get("curves", []),  # per stage: [episodes, true, received] per individual
        }
        self.storage.save_json("summary.json", summary)
        if self.log:
            summary["weights_artifact"] = self.log.final(summary, best_agents)
        if choice.excluded:
            self.say(f"excluded (non-finite rewards or weights): individuals {list(choice.excluded)}")
        self.say(f"chosen on {ev.validation_episodes} {ev.validation_rewards} validation episodes: ind {best}; "
                 f"test ({ev.test_episodes} noise-free episodes, other seeds): " + "  ".join(
                     f"ind {i} {m:.2f}" for i, m in enumerate(means)) +
                 f"; random {random:.2f}, scripted {scripted:.2f}")  # fmt: skip
        return summary
