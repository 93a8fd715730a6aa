"""Algorithm 1 (EDPC) as plain code: the controller decides, a ``population.Population`` trains. No Ray here.

The controller decides (validation gathering, selection, mutation, merge, the final test) and the individuals
train, in this process (``population.LocalPopulation``) or as Ray actors (``actors.RayPopulation``, run by the
``actors.EDPCController`` actor). Decisions are made in individual order from streams derived from the root seed
(never in completion order), so the same config and seed give the same lineage. Every stage boundary is a
checkpoint: each individual's agents in ``stage_<s>.pt`` and the controller's record in ``controller.json``
(written last, the commit point), from which ``--resume`` continues at the next stage.

Stage numbering, the one place it is written down: a ``stage_index`` s is 0-based (``curriculum.stages[s]``,
``stage_<s>.pt`` / ``stage_<s>_start.pt``, ``finished_stages`` and ``curves[i]["stage"]`` in ``controller.json``,
the ``stage`` argument of ``tracking.StageLogger``, ``stage`` in results records); a ``stage_number`` s + 1 is
1-based, for people (the progress lines ``stage 2/2 ...``, error messages, the learning-curve plot titles).
MLflow keys name a stage by its N (``train/N6/...``), not by a number.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from edpc_ray.config import RunConfig
from edpc_ray.evolution import NonFiniteError, breed, choose_output, fitness
from edpc_ray.individual import EVAL_BATCH, IDLE_ON_FOOD, idle_agents
from edpc_ray.population import Origin, Population
from edpc_ray.seeding import derive_seed, numpy_rng
from edpc_ray.storage import Storage

if TYPE_CHECKING:
    from edpc_ray.tracking import StageLogger

PROGRESS_CHUNKS = 10  # train calls per stage and individual: progress lines and crash-loss granularity
CURVE_POINTS = 100  # learning-curve points kept per stage and individual (results records stay small)
RECORD = "controller.json"


@dataclass(frozen=True)
class StageRecord:
    """One finished stage of a run, as kept in ``controller.json``."""

    stage_index: int  # 0-based
    episodes: int  # episodes each individual trained (whole rounds of games)
    lineage: dict[str, Any] | None = None  # how its population was bred (``BreedRecord.to_dict``); None: fresh
    validation: list[list[float]] | None = None  # per individual, per agent: the validation that bred it
    curve: dict[str, Any] | None = None  # its learning curves (None in records from before they were kept)


@dataclass(frozen=True)
class ControllerRecord:
    """``controller.json``: the finished stages of a run; its JSON layout is the one runs have always written."""

    run_id: str | None
    stages: tuple[StageRecord, ...] = ()
    nodes: tuple[str, ...] = ()  # Ray node of each individual (of the latest driver)

    def to_json(self) -> dict[str, Any]:
        return {
            "finished_stages": [s.stage_index for s in self.stages],
            "lineage": [s.lineage for s in self.stages],
            "validation": [s.validation for s in self.stages if s.validation is not None],  # boundaries 1, 2, ...
            "run_id": self.run_id,
            "curves": [s.curve for s in self.stages if s.curve is not None],
            "nodes": list(self.nodes),
            "stage_episodes": [s.episodes for s in self.stages],  # where the run's metric step resumes
        }

    @classmethod
    def from_json(cls, tree: dict[str, Any], config: RunConfig) -> ControllerRecord:
        """A record as written by any version: one without ``stage_episodes`` counts the configured episodes."""
        b, curves = config.individual.n_envs, {c["stage"]: c for c in tree.get("curves", [])}
        validation, episodes = tree.get("validation", []), tree.get("stage_episodes", [])
        stages = tuple(
            StageRecord(
                stage_index=s,
                episodes=episodes[s] if s < len(episodes) else math.ceil(config.curriculum.stages[s][1] / b) * b,
                lineage=tree["lineage"][s] if s < len(tree["lineage"]) else None,
                validation=validation[s - 1] if 1 <= s <= len(validation) else None,
                curve=curves.get(s),
            )
            for s in tree["finished_stages"]
        )  # fmt: skip
        return cls(run_id=tree.get("run_id"), stages=stages, nodes=tuple(tree.get("nodes", [])))


@dataclass(frozen=True)
class RunSummary:
    """A finished run: the controller's final test and what it kept (``summary.json`` is ``to_dict()``).

    Rewards are mean per-agent episode rewards; ``test_*`` on T_o noise-free test games, ``selection_*`` on the
    T_m validation episodes that chose ``best_individual``. The last fields are filled in by the driver.
    """

    test_rewards: list[float]  # per individual
    test_agent_rewards: list[list[float]]  # per individual, per agent
    test_stderr: float  # of the chosen individual's mean, over the test episodes
    selection_rewards: list[list[float]]  # per individual, per agent
    selection_fitness: list[float]
    excluded: list[int]  # individuals with non-finite rewards or weights
    validation: list[list[list[float]]]  # per stage boundary (1, 2, ...), per individual, per agent
    best_individual: int
    best_of: int  # K
    best_test_reward: float
    reference: dict[str, float]  # "random", "scripted": on the same test games
    fraction_of_scripted: float
    n_agents: int  # the final stage's N
    storage: str
    nodes: list[str]
    pids: list[int]
    lineage: list[dict[str, Any] | None]  # per stage (``BreedRecord.to_dict``; None for the first)
    curves: list[dict[str, Any]]  # per stage: [episodes, true, received] per individual
    weights_artifact: str | None = None  # the chosen set's safetensors in MLflow
    run_id: str | None = None
    tracking_uri: str | None = None
    run_dir: str | None = None
    record: str | None = None  # the results record written

    def to_dict(self) -> dict[str, Any]:
        """The summary as JSON (the layout of ``summary.json`` and of ``results.build_record``'s input)."""
        late = ("weights_artifact", "run_id", "tracking_uri", "run_dir", "record")
        return {k: v for k, v in dataclasses.asdict(self).items() if k not in late or v is not None}

    def replace(self, **changes: Any) -> RunSummary:
        return dataclasses.replace(self, **changes)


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
    """Algorithm 1 over ``population``, checkpointing into ``storage``; ``log``: MLflow logging (None: off)."""

    def __init__(
        self, config: RunConfig, population: Population, storage: Storage, run_id: str | None = None,
        log: StageLogger | None = None,
    ) -> None:  # fmt: skip
        self.config = config
        self.population = population
        self.storage = storage
        self.stages = config.curriculum.stages
        self.log = log
        self.record = ControllerRecord(run_id=run_id)

    def say(self, text: str) -> None:
        print(f"[edpc] {text}", flush=True)

    def run(self, resume: bool = False) -> RunSummary:
        """Every stage not finished yet (``resume``: after those in ``controller.json``), then the final test."""
        if resume and self.storage.exists(RECORD):
            self.record = ControllerRecord.from_json(self.storage.load_json(RECORD), self.config)
            done = len(self.record.stages)
            if self.log:
                self.log.resume(sum(s.episodes for s in self.record.stages))
            if done:
                self.population.restore(f"stage_{done - 1}.pt")
                self.say(f"resuming after stage {done}/{len(self.stages)}")
        nodes = tuple(n for n, _ in self.population.nodes())
        self.record = dataclasses.replace(self.record, nodes=nodes)
        for stage_index in range(len(self.record.stages), len(self.stages)):
            self._stage(stage_index)
        return self._final_test()

    def _stage(self, stage_index: int) -> None:
        n_agents, episodes = self.stages[stage_index]
        seeds = [derive_seed(self.config.seed, "individual", stage_index, k) for k in range(len(self.population))]
        lineage = validation = None
        if stage_index == 0:
            self.population.start_stage(0, n_agents, seeds, None)
        else:
            lineage, validation = self._breed(stage_index, seeds)
        trained, curve = self._train(stage_index, n_agents, episodes)
        if self.log:
            self.log.stage_end(stage_index)
        self.population.checkpoint(f"stage_{stage_index}.pt")
        stage = StageRecord(stage_index, trained, lineage, validation, curve)
        self.record = dataclasses.replace(self.record, stages=(*self.record.stages, stage))
        self.storage.save_json(RECORD, self.record.to_json())  # commit point of the stage
        self.say(f"stage {stage_index + 1}/{len(self.stages)} finished and checkpointed")

    def _train(self, stage_index: int, n_agents: int, episodes: int) -> tuple[int, dict[str, Any]]:
        """Train every individual for ``episodes`` (whole rounds of games); returns the episodes trained and the
        stage's learning curves (noise-free training reward against episodes, Fig. 3)."""
        c, stage_number = self.config, stage_index + 1
        b = c.individual.n_envs
        chunk = max(b, math.ceil(episodes / PROGRESS_CHUNKS / b) * b)
        done, start = 0, time.perf_counter()
        last_print = -math.inf
        rounds: list[list[tuple[int, float, float]]] = [[] for _ in range(len(self.population))]
        dtypes: list[str] = []  # what each individual's updates ran in (learner.dtype as its device resolved it)
        while done < episodes:
            # a target, not an increment: an individual that fell back to an older checkpoint catches up
            target = min(done + chunk, episodes)
            reports = self.population.train_until(target)  # individual order
            done = math.ceil(target / b) * b
            for k, (curve, r) in enumerate(zip(rounds, reports, strict=True)):
                if r.curve:  # an individual that fell back re-trains episodes: keep the history of its weights
                    curve[:] = [p for p in curve if p[0] < r.curve[0][0]]
                curve.extend(r.curve)
                for updates, idle, source in r.repairs:  # learner.idle_repair_every
                    self.say(f"stage {stage_number}/{len(self.stages)} N={n_agents} ind {k}: after {updates} updates "
                             f"idle agent {idle} <- copy of agent {source}")  # fmt: skip
            if not dtypes:
                dtypes = [r.dtype for r in reports]
                self.say(f"stage {stage_number}/{len(self.stages)} N={n_agents}: learners update in "
                         f"{', '.join(sorted(set(dtypes)))} (learner.dtype={c.learner.dtype})")  # fmt: skip
            elapsed = time.perf_counter() - start
            if self.log:
                self.log.train(stage_index, n_agents, reports)
            if time.perf_counter() - last_print >= c.progress_every_s or done >= episodes:
                last_print = time.perf_counter()
                eta = elapsed / done * (episodes - done)
                for k, r in enumerate(reports):
                    self.say(
                        f"stage {stage_number}/{len(self.stages)} N={n_agents} ind {k}: {done}/{episodes} episodes  "
                        f"reward noisy {r.mean_reward:8.2f} true {r.mean_true_reward:8.2f}  "
                        f"{r.env_steps_per_s:7.0f} steps/s {r.updates_per_s:5.1f} upd/s  ETA {_fmt_eta(eta)}"
                    )
        curve = {
            "stage": stage_index, "n_agents": n_agents, "episodes": done,
            "wall_s": round(time.perf_counter() - start, 1), "dtypes": dtypes,
            "individuals": [compress_curve(r) for r in rounds],
        }  # fmt: skip
        return done, curve

    def _breed(self, stage_index: int, seeds: list[int]) -> tuple[dict[str, Any], list[list[float]]]:
        """Algorithm 1 lines 4-14: validate, select, mutate, merge, ship the agents individual to individual.
        Returns the breeding record and the validation rewards (per individual, per agent) it was made from."""
        c, ev = self.config, self.config.evolution
        finished_number = stage_index  # the 1-based number of the stage whose population is validated
        rewards = self.population.validate(ev.validation_episodes, ev.validation_rewards)
        diverged = [k for k, r in enumerate(rewards) if not np.all(np.isfinite(r))]
        if diverged:  # never breed from NaN: eq. 16 and Alg. 2 are undefined there
            raise NonFiniteError(
                f"stage {finished_number}: individuals {diverged} have non-finite validation rewards "
                f"{[np.asarray(rewards[k]).tolist() for k in diverged]} (diverged training); the run stops here, "
                f"its last finished stage ({finished_number}) stays checkpointed"
            )
        fits = np.array([fitness(r) for r in rewards])
        idle = self._idle_agents(stage_index - 1)
        lineage, record = breed(
            fits, rewards, method=ev.parent_selection, mutate=ev.mutation, mutation_prob=ev.mutation_prob,
            alpha=ev.selection_alpha, top_n=ev.top_n, form=ev.selection_form,
            rng=numpy_rng(c.seed, "breed", stage_index), pairing=ev.pairing,
        )  # fmt: skip
        if self.log:
            self.log.breed(stage_index, rewards, fits, record)
        for k, (f, r) in enumerate(zip(fits, rewards, strict=True)):
            self.say(f"stage {finished_number}: validation ind {k}: fitness {f:.2f}  agents {np.round(r, 2).tolist()}"
                     + (f"  idle agents {idle[k]}" if idle[k] else ""))  # fmt: skip
        self.say(f"stage {stage_index + 1}: lineage " + "; ".join(
            f"child {k} <- " + " ".join(f"{o.parent}.{o.agent}" for o in child) for k, child in enumerate(lineage)
        ))  # fmt: skip
        origins: list[list[Origin]] = [[(o.parent, o.agent) for o in child] for child in lineage]
        self.population.start_stage(stage_index, self.stages[stage_index][0], seeds, origins)
        return record.to_dict(), [r.tolist() for r in rewards]

    def _idle_agents(self, stage_index: int, excluded: tuple[int, ...] = ()) -> list[list[int]]:
        """Which agents of each individual are idle at the end of stage ``stage_index`` (``Individual.ends_on_food``
        below ``IDLE_ON_FOOD``, on noise-free games of their own seed; a diagnostic: it decides nothing, draws from
        no individual's streams), logged as ``validate/N<n>/ind<k>/idle_agents``. ``excluded`` individuals (non-finite
        weights) get none: their count would mean nothing."""
        shares = self.population.ends_on_food(EVAL_BATCH, derive_seed(self.config.seed, "on_food", stage_index))
        idle = [[] if k in excluded else idle_agents(s) for k, s in enumerate(shares)]
        if self.log:
            self.log.idle_agents(stage_index, {k: len(agents) for k, agents in enumerate(idle) if k not in excluded})
        return idle

    def _final_test(self) -> RunSummary:
        """Algorithm 1 lines 17-19, without selection bias: choose the set on validation episodes, then report
        its test reward from T_o noise-free episodes on seeds that did not choose it.

        Choosing: T_m episodes (``evolution.validation_rewards``, as the stage boundaries) on a seed of its own;
        individuals with non-finite rewards or weights are excluded (all excluded: ``NonFiniteError``). Testing:
        every individual, and the random and scripted references at the same N, on the same T_o test games.
        """
        ev, pop = self.config.evolution, self.population
        select_seed, seed = derive_seed(self.config.seed, "select"), derive_seed(self.config.seed, "test")
        selection = pop.validate(ev.validation_episodes, ev.validation_rewards, select_seed)
        choice = choose_output(selection, pop.weights_finite())
        episodes = pop.episode_rewards(ev.test_episodes, "true", seed)
        random, scripted = (
            float(np.mean(r)) for r in [pop.validate(ev.test_episodes, "true", seed, p, members=[0])[0]
                                        for p in ("random", "scripted")]
        )  # fmt: skip
        rewards = [e.mean(0) for e in episodes]  # (N,) per individual
        means = [float(np.mean(r)) for r in rewards]
        best = choice.best
        if not np.isfinite(means[best]):
            raise NonFiniteError(f"the chosen individual {best} has a non-finite test reward {means[best]}")
        best_agents = pop.all_agent_weights(best)
        idle = self._idle_agents(len(self.stages) - 1, tuple(choice.excluded))
        fraction = (means[best] - random) / (scripted - random) if scripted != random else float("nan")
        stages = self.record.stages
        summary = RunSummary(
            test_rewards=means, test_agent_rewards=[r.tolist() for r in rewards],
            test_stderr=_stderr(episodes[best].mean(1)), selection_rewards=[r.tolist() for r in selection],
            selection_fitness=list(choice.fitnesses), excluded=list(choice.excluded),
            validation=[s.validation for s in stages if s.validation is not None], best_individual=best,
            best_of=len(pop), best_test_reward=means[best], reference={"random": random, "scripted": scripted},
            fraction_of_scripted=fraction, n_agents=self.stages[-1][0], storage=self.storage.uri,
            nodes=list(self.record.nodes), pids=[pid for _, pid in pop.nodes()],
            lineage=[s.lineage for s in stages], curves=[s.curve for s in stages if s.curve is not None],
        )  # fmt: skip
        self.storage.save_json("summary.json", summary.to_dict())
        if self.log:
            summary = summary.replace(weights_artifact=self.log.final(summary.to_dict(), best_agents))
        if choice.excluded:
            self.say(f"excluded (non-finite rewards or weights): individuals {list(choice.excluded)}")
        if any(idle):
            which = "  ".join(f"ind {k} {agents}" for k, agents in enumerate(idle) if agents)
            self.say(f"idle agents (ending < {IDLE_ON_FOOD:.0%} of {EVAL_BATCH} games on a food, played by the "
                     f"mode): {which}")  # fmt: skip
        self.say(f"chosen on {ev.validation_episodes} {ev.validation_rewards} validation episodes: ind {best}; "
                 f"test ({ev.test_episodes} noise-free episodes, other seeds): " + "  ".join(
                     f"ind {i} {m:.2f}" for i, m in enumerate(means)) +
                 f"; random {random:.2f}, scripted {scripted:.2f}")  # fmt: skip
        return summary
