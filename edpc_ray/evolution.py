"""EDPC's evolutionary operators (Algorithm 1 lines 7-12, Algorithm 2, eq. 16), as pure numpy functions.

Individuals are agent sets of one stage; agents are genes. Every operator takes an explicit
``np.random.Generator`` (if it draws) and returns its result together with a frozen record of what it decided,
so the controller can log the lineage of every agent. Indices are 0-based: an individual index is a position
in the previous stage's population, an agent index a position within that individual.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations_with_replacement
from typing import Any

import numpy as np

SELECTION_FORMS = ("monotone", "paper")
PARENT_METHODS = ("proportionate", "top_n")


@dataclass(frozen=True)
class SelectionRecord:
    """Which individuals were chosen as parents, and their probabilities (None for deterministic top-n)."""

    method: str
    probabilities: tuple[float, ...] | None
    parents: tuple[tuple[int, int], ...]

    def to_dict(self) -> dict[str, Any]:
        probs = None if self.probabilities is None else list(self.probabilities)
        return {"method": self.method, "probabilities": probs, "parents": [list(p) for p in self.parents]}


@dataclass(frozen=True)
class Replacement:
    """Alg. 2: the agent at ``position`` became a copy of agent ``source`` of the same set."""

    position: int
    source: int
    draw: float  # s ~ U(0, 1) of Alg. 2 line 3, which was < mu
    candidates: tuple[int, ...]  # C of Alg. 2 line 5, the agents with strictly higher reward

    def to_dict(self) -> dict[str, Any]:
        out = {"position": self.position, "source": self.source, "draw": self.draw}
        return {**out, "candidates": list(self.candidates)}


@dataclass(frozen=True)
class AgentOrigin:
    """Where a child's agent takes its weights from: agent ``agent`` of last stage's individual ``parent``."""

    parent: int
    agent: int


@dataclass(frozen=True)
class BreedRecord:
    """Everything decided at one stage boundary, child by child in individual order."""

    method: str
    mutate: bool
    mutation_prob: float
    alpha: float
    form: str
    top_n: int
    fitnesses: tuple[float, ...]
    selection: SelectionRecord
    replacements: tuple[tuple[tuple[Replacement, ...], tuple[Replacement, ...]], ...]  # [child][slot]
    lineage: tuple[tuple[AgentOrigin, ...], ...]  # [child][agent]

    def to_dict(self) -> dict[str, Any]:
        """Plain python types only (JSON-serialisable), for the lineage artifact."""
        return {
            "method": self.method,
            "mutate": self.mutate,
            "mutation_prob": self.mutation_prob,
            "alpha": self.alpha,
            "form": self.form,
            "top_n": self.top_n,
            "fitnesses": list(self.fitnesses),
            "selection": self.selection.to_dict(),
            "children": [
                {
                    "parents": list(self.selection.parents[k]),
                    "replacements": [[r.to_dict() for r in slot] for slot in self.replacements[k]],
                    "lineage": [{"parent": o.parent, "agent": o.agent} for o in self.lineage[k]],
                }
                for k in range(len(self.lineage))
            ],
        }


def _as_rewards(values: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _check_n_children(n_children: int) -> None:
    if int(n_children) != n_children or n_children < 1:
        raise ValueError(f"n_children (evolution.population_size) must be an integer >= 1, got {n_children}")


def fitness(agent_rewards: np.ndarray) -> float:
    """r_A of Section IV-B: the mean over agents of their mean episode reward.

    Args:
        agent_rewards: Shape (n_agents,), each agent's mean episode reward over T_m validation episodes.
    Returns:
        The individual's fitness.
    """
    return float(_as_rewards(agent_rewards, "agent_rewards").mean())


def selection_probabilities(fitnesses: np.ndarray, alpha: float, form: str = "monotone") -> np.ndarray:
    """Eq. 16: P(A) ∝ exp(alpha * x_A / r_max), r_max = max_A |r_A|.

    ``form="paper"`` uses x_A = |r_A| as printed, which makes a large *negative* reward as likely as a large
    positive one. ``form="monotone"`` (the default) uses x_A = r_A, so a higher reward is always likelier; the
    two agree whenever all rewards are non-negative. When every r_A is 0 the probabilities are uniform. The
    exponent's maximum is subtracted before ``exp`` for numerical stability.

    Args:
        fitnesses: Shape (K,), r_A of each individual.
        alpha: Exponential mapping parameter (>= 0); 0 gives uniform probabilities.
        form: "monotone" or "paper".
    Returns:
        Shape (K,), selection probabilities summing to 1.
    """
    r = _as_rewards(fitnesses, "fitnesses")
    if form not in SELECTION_FORMS:
        raise ValueError(f"evolution.selection_form must be one of {SELECTION_FORMS}, got {form!r}")
    if not np.isfinite(alpha) or alpha < 0:
        raise ValueError(f"evolution.selection_alpha must be finite and >= 0, got {alpha}")
    r_max = float(np.max(np.abs(r)))
    if r_max == 0.0:
        return np.full(r.shape, 1.0 / r.size)
    x = np.abs(r) if form == "paper" else r
    z = alpha * x / r_max
    w = np.exp(z - z.max())
    return w / w.sum()


def reward_proportionate_parents(
    fitnesses: np.ndarray, alpha: float, n_children: int, rng: np.random.Generator, form: str = "monotone"
) -> tuple[np.ndarray, SelectionRecord]:
    """Alg. 1 lines 7-11: two parents per child, each drawn independently with eq. 16's probabilities.

    Draws are with replacement, child by child and slot by slot (row-major order), so the same individual may
    be both parents of a child: the paper does not forbid it, and such a child is two (differently mutated)
    copies of one agent set.

    Args:
        fitnesses: Shape (K,), r_A of each individual.
        n_children: Number of children to breed (K of the next stage).
    Returns:
        parents, shape (n_children, 2), individual indices; and the selection record.
    """
    _check_n_children(n_children)
    probs = selection_probabilities(fitnesses, alpha, form)
    parents = rng.choice(probs.size, size=(n_children, 2), replace=True, p=probs).astype(np.int64)
    record = SelectionRecord(
        method="proportionate",
        probabilities=tuple(float(p) for p in probs),
        parents=tuple((int(a), int(b)) for a, b in parents),
    )
    return parents, record


def epc_top_n_parents(fitnesses: np.ndarray, n_children: int, top_n: int = 2) -> tuple[np.ndarray, SelectionRecord]:
    """EPC's crossover ([21]): the top-n individuals are the parents, children are their pairings.

    Our documented reading: rank individuals by fitness (descending, ties to the lower index), take the
    top ``top_n`` and enumerate ``combinations_with_replacement(ranked_top_n, 2)`` in rank order, cycling when
    ``n_children`` exceeds their number. For top_n = 2 and K = 3 this gives (best, best), (best, second),
    (second, second). Deterministic: no rng.

    Args:
        fitnesses: Shape (K,), r_A of each individual.
        n_children: Number of children to breed.
        top_n: Number of parent individuals, 1 <= top_n <= K.
    Returns:
        parents, shape (n_children, 2), individual indices; and the selection record.
    """
    r = _as_rewards(fitnesses, "fitnesses")
    _check_n_children(n_children)
    if int(top_n) != top_n or not 1 <= top_n <= r.size:
        raise ValueError(f"evolution.top_n must be an integer in [1, {r.size}], got {top_n}")
    ranked = np.argsort(-r, kind="stable")[:top_n]
    pairs = list(combinations_with_replacement([int(i) for i in ranked], 2))
    chosen = [pairs[k % len(pairs)] for k in range(n_children)]
    parents = np.array(chosen, dtype=np.int64).reshape(n_children, 2)
    return parents, SelectionRecord(method="top_n", probabilities=None, parents=tuple(chosen))


def reward_guided_mutation(
    agent_rewards: np.ndarray, mutation_prob: float, rng: np.random.Generator
) -> tuple[np.ndarray, list[Replacement]]:
    """Algorithm 2: each agent, with probability mu, becomes a copy of a better agent of the same set.

    For each agent i in order one s ~ U(0, 1) is always drawn (Alg. 2 line 3), so the stream of mutation
    decisions does not depend on the rewards; only when s < mu and the candidate set
    C = {l : reward[l] > reward[i]} (strictly greater, line 5) is non-empty is a second draw made, picking a
    source uniformly from C (line 6). With an empty C the agent is kept, so the best agent is never replaced;
    mu = 0 gives the identity. Sources index the *original* set (no chained copies).

    Args:
        agent_rewards: Shape (n_agents,), mean validation reward of each agent over T_m episodes.
        mutation_prob: mu, in [0, 1].
    Returns:
        source index per position of the mutated set, shape (n_agents,), and what was replaced.
    """
    r = _as_rewards(agent_rewards, "agent_rewards")
    if not 0.0 <= mutation_prob <= 1.0:
        raise ValueError(f"evolution.mutation_prob must be in [0, 1], got {mutation_prob}")
    sources = np.arange(r.size, dtype=np.int64)
    replacements: list[Replacement] = []
    for i in range(r.size):
        s = float(rng.random())
        if s < mutation_prob:
            candidates = np.flatnonzero(r > r[i])
            if candidates.size > 0:
                source = int(candidates[rng.integers(candidates.size)])
                sources[i] = source
                replacements.append(Replacement(i, source, s, tuple(int(c) for c in candidates)))
    return sources, replacements


def child_lineage(parents: tuple[int, int], sources_a: np.ndarray, sources_b: np.ndarray) -> tuple[AgentOrigin, ...]:
    """Alg. 1 line 12, A^{s+1} = P1' ∪ P2': where each of the child's agents takes its weights from.

    Args:
        parents: (index of P1, index of P2) in the previous stage's population.
        sources_a: Shape (N,), source agent per position of the mutated P1' (from ``reward_guided_mutation``).
        sources_b: Shape (N,), likewise for P2'.
    Returns:
        2N origins: P1' agents first, then P2' agents.
    """
    pa, pb = int(parents[0]), int(parents[1])
    return tuple(AgentOrigin(pa, int(s)) for s in np.asarray(sources_a)) + tuple(
        AgentOrigin(pb, int(s)) for s in np.asarray(sources_b)
    )


def breed(
    fitnesses_per_individual: np.ndarray,
    agent_rewards_per_individual: list[np.ndarray],
    *,
    method: str,
    mutate: bool,
    mutation_prob: float,
    alpha: float,
    rng: np.random.Generator,
    top_n: int = 2,
    form: str = "monotone",
) -> tuple[list[tuple[AgentOrigin, ...]], BreedRecord]:
    """One stage boundary (Alg. 1 lines 7-14): K children from the K individuals of the last stage.

    Parents of all K children are chosen first; then, child by child and slot by slot, each selected parent
    gets a fresh mutation (Alg. 1 line 10 runs inside the j loop, so the two slots of a child that share one
    parent are mutated independently). Selection does not depend on mutation outcomes, so drawing it first is
    distributionally the same as the paper's interleaving. ``method="top_n"`` with ``mutate=False`` is EPC;
    Table II's ablations are the other combinations.

    Args:
        fitnesses_per_individual: Shape (K,), r_A of each individual.
        agent_rewards_per_individual: K arrays of shape (N,), per-agent mean validation rewards.
        method: "proportionate" (eq. 16) or "top_n" (EPC).
        mutate: Whether to apply reward-guided mutation.
    Returns:
        The lineage of each child (2N origins each) and the record of every decision.
    """
    fits = _as_rewards(fitnesses_per_individual, "fitnesses_per_individual")
    name = "agent_rewards_per_individual"
    rewards = [_as_rewards(r, f"{name}[{k}]") for k, r in enumerate(agent_rewards_per_individual)]
    if len(rewards) != fits.size:
        raise ValueError(f"{name} has {len(rewards)} entries but there are {fits.size} fitnesses")
    if not 0.0 <= mutation_prob <= 1.0:
        raise ValueError(f"evolution.mutation_prob must be in [0, 1], got {mutation_prob}")
    n_children = fits.size
    if method == "proportionate":
        parents, selection = reward_proportionate_parents(fits, alpha, n_children, rng, form)
    elif method == "top_n":
        parents, selection = epc_top_n_parents(fits, n_children, top_n)
    else:
        raise ValueError(f"evolution.parent_selection must be one of {PARENT_METHODS}, got {method!r}")
    lineage: list[tuple[AgentOrigin, ...]] = []
    replacements: list[tuple[tuple[Replacement, ...], tuple[Replacement, ...]]] = []
    for a, b in parents:
        slots = []
        for parent in (int(a), int(b)):
            if mutate:
                sources, reps = reward_guided_mutation(rewards[parent], mutation_prob, rng)
            else:
                sources, reps = np.arange(rewards[parent].size, dtype=np.int64), []
            slots.append((sources, tuple(reps)))
        lineage.append(child_lineage((int(a), int(b)), slots[0][0], slots[1][0]))
        replacements.append((slots[0][1], slots[1][1]))
    record = BreedRecord(
        method=method,
        mutate=bool(mutate),
        mutation_prob=float(mutation_prob),
        alpha=float(alpha),
        form=form,
        top_n=int(top_n),
        fitnesses=tuple(float(f) for f in fits),
        selection=selection,
        replacements=tuple(replacements),
        lineage=tuple(lineage),
    )
    return lineage, record


class NonFiniteError(RuntimeError):
    """Every individual's rewards or weights are non-finite (diverged): there is no output to choose."""


@dataclass(frozen=True)
class OutputChoice:
    """Algorithm 1 line 19: which individual's set is the run's output, and which could not be chosen."""

    best: int
    fitnesses: tuple[float, ...]  # r_A on the choosing episodes; nan where excluded
    excluded: tuple[int, ...]  # individuals with non-finite choosing rewards or non-finite weights

    def to_dict(self) -> dict[str, Any]:
        return {"best": self.best, "fitnesses": list(self.fitnesses), "excluded": list(self.excluded)}


def choose_output(agent_rewards_per_individual: list[np.ndarray], finite_weights: list[bool]) -> OutputChoice:
    """The individual with the highest fitness among those whose rewards and weights are all finite.

    A diverged individual (NaN/inf rewards or weights) is excluded, never chosen: ``np.argmax`` would pick the
    first NaN. Ties go to the lowest index. The choosing episodes must not be the ones the output's reward is
    reported on (the controller tests on other seeds), or the best-of-K number is biased upwards.

    Args:
        agent_rewards_per_individual: K arrays of shape (N,), per-agent mean reward on the choosing episodes.
        finite_weights: K flags, whether each individual's weights are all finite.
    Raises:
        NonFiniteError: when every individual is excluded.
    """
    if len(agent_rewards_per_individual) != len(finite_weights) or not finite_weights:
        raise ValueError("choose_output needs one reward array and one weight flag per individual (K >= 1)")
    fits, excluded = [], []
    for k, (rewards, ok) in enumerate(zip(agent_rewards_per_individual, finite_weights, strict=True)):
        arr = np.asarray(rewards, dtype=np.float64)
        if ok and arr.size and np.all(np.isfinite(arr)):
            fits.append(float(arr.mean()))
        else:
            fits.append(float("nan"))
            excluded.append(k)
    if len(excluded) == len(fits):
        raise NonFiniteError(
            f"all {len(fits)} individuals have non-finite rewards or weights (diverged training: lower the "
            "learning rates or check the config); no agent set is chosen"
        )
    best = int(np.nanargmax(fits))
    return OutputChoice(best=best, fitnesses=tuple(fits), excluded=tuple(excluded))
