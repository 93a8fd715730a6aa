"""Unit tests of EDPC's evolutionary operators (eq. 16, Algorithms 1 and 2)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from edpc_ray.evolution import (
    AgentOrigin,
    BreedRecord,
    Replacement,
    breed,
    child_lineage,
    epc_top_n_parents,
    fitness,
    reward_guided_mutation,
    reward_proportionate_parents,
    selection_probabilities,
)


def _eq16_by_hand(rewards: list[float], alpha: float, absolute: bool) -> list[float]:
    r_max = max(abs(r) for r in rewards)
    weights = [math.exp(alpha * (abs(r) if absolute else r) / r_max) for r in rewards]
    return [w / sum(weights) for w in weights]


def test_fitness_is_mean_of_agent_rewards() -> None:
    assert fitness(np.array([1.0, 2.0, 6.0])) == pytest.approx(3.0)
    assert isinstance(fitness(np.array([1.0])), float)


@pytest.mark.parametrize("bad", [np.array([]), np.array([[1.0, 2.0]]), np.array([1.0, np.nan]), np.array([np.inf])])
def test_fitness_rejects_bad_input(bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match="agent_rewards"):
        fitness(bad)


@pytest.mark.parametrize("form", ["monotone", "paper"])
def test_selection_probabilities_match_eq16_positive_rewards(form: str) -> None:
    rewards = [10.0, 20.0, 40.0]
    probs = selection_probabilities(np.array(rewards), alpha=3.0, form=form)
    assert probs == pytest.approx(_eq16_by_hand(rewards, 3.0, absolute=form == "paper"), rel=1e-12)
    assert probs.sum() == pytest.approx(1.0)


def test_selection_forms_differ_on_negative_rewards() -> None:
    rewards = [-40.0, -10.0, 5.0]
    monotone = selection_probabilities(np.array(rewards), alpha=3.0, form="monotone")
    paper = selection_probabilities(np.array(rewards), alpha=3.0, form="paper")
    assert monotone == pytest.approx(_eq16_by_hand(rewards, 3.0, absolute=False), rel=1e-12)
    assert paper == pytest.approx(_eq16_by_hand(rewards, 3.0, absolute=True), rel=1e-12)
    # by hand: monotone exp(-3), exp(-0.75), exp(0.375); paper exp(3), exp(0.75), exp(0.375)
    assert monotone[0] == pytest.approx(math.exp(-3) / (math.exp(-3) + math.exp(-0.75) + math.exp(0.375)))
    assert paper[0] == pytest.approx(math.exp(3) / (math.exp(3) + math.exp(0.75) + math.exp(0.375)))
    assert np.argmax(monotone) == 2 and np.argmax(paper) == 0
    assert monotone.sum() == pytest.approx(1.0) and paper.sum() == pytest.approx(1.0)


def test_selection_probabilities_edge_cases() -> None:
    assert selection_probabilities(np.zeros(4), alpha=3.0) == pytest.approx([0.25] * 4)
    assert selection_probabilities(np.array([1.0, 5.0, -2.0]), alpha=0.0) == pytest.approx([1 / 3] * 3)
    huge = selection_probabilities(np.array([1e300, -1e300, 0.0]), alpha=700.0)
    assert np.all(np.isfinite(huge)) and huge.sum() == pytest.approx(1.0)


def test_selection_probabilities_sum_to_one_randomly() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        r = rng.normal(scale=rng.uniform(0.1, 100.0), size=int(rng.integers(1, 8)))
        for form in ("monotone", "paper"):
            probs = selection_probabilities(r, alpha=float(rng.uniform(0, 10)), form=form)
            assert probs.sum() == pytest.approx(1.0) and np.all(probs > 0)


def test_selection_bad_inputs() -> None:
    with pytest.raises(ValueError, match=r"evolution\.selection_form.*'monotone'.*'paper'"):
        selection_probabilities(np.array([1.0, 2.0]), alpha=3.0, form="abs")
    with pytest.raises(ValueError, match=r"evolution\.selection_alpha"):
        selection_probabilities(np.array([1.0, 2.0]), alpha=-1.0)
    with pytest.raises(ValueError, match="fitnesses"):
        selection_probabilities(np.array([1.0, np.nan]), alpha=3.0)
    with pytest.raises(ValueError, match="n_children"):
        reward_proportionate_parents(np.array([1.0, 2.0]), 3.0, 0, np.random.default_rng(0))


def test_proportionate_parents_shape_and_determinism() -> None:
    fits = np.array([1.0, -3.0, 2.5])
    parents, record = reward_proportionate_parents(fits, 3.0, 5, np.random.default_rng(7))
    again, record_again = reward_proportionate_parents(fits, 3.0, 5, np.random.default_rng(7))
    assert parents.shape == (5, 2) and np.issubdtype(parents.dtype, np.integer)
    assert np.array_equal(parents, again) and record == record_again
    assert record.parents == tuple((int(a), int(b)) for a, b in parents)
    assert record.probabilities == pytest.approx(tuple(selection_probabilities(fits, 3.0)))


@pytest.mark.parametrize("form", ["monotone", "paper"])
def test_proportionate_frequencies_match_probabilities(form: str) -> None:
    fits = np.array([-5.0, 1.0, 3.0, 4.0])
    n_children = 20_000
    rng = np.random.default_rng(123)
    parents, record = reward_proportionate_parents(fits, 3.0, n_children, rng, form=form)
    n = parents.size
    probs = np.array(record.probabilities)
    freqs = np.bincount(parents.ravel(), minlength=fits.size) / n
    stderr = np.sqrt(probs * (1 - probs) / n)
    assert np.all(np.abs(freqs - probs) < 5 * stderr)
    # slots are independent draws: the joint frequency of (i, j) factorises
    joint = np.mean((parents[:, 0] == 3) & (parents[:, 1] == 3))
    p33 = probs[3] ** 2
    assert abs(joint - p33) < 5 * np.sqrt(p33 * (1 - p33) / n_children)


def test_epc_top_two_pairings() -> None:
    fits = np.array([0.5, 3.0, -1.0, 2.0])
    parents, record = epc_top_n_parents(fits, n_children=3)
    assert parents.tolist() == [[1, 1], [1, 3], [3, 3]]
    assert record.method == "top_n" and record.probabilities is None
    cycled, _ = epc_top_n_parents(fits, n_children=5)
    assert cycled.tolist() == [[1, 1], [1, 3], [3, 3], [1, 1], [1, 3]]
    three, _ = epc_top_n_parents(fits, n_children=6, top_n=3)
    assert three.tolist() == [[1, 1], [1, 3], [1, 0], [3, 3], [3, 0], [0, 0]]


def test_epc_ties_go_to_lower_index_and_bad_top_n() -> None:
    parents, _ = epc_top_n_parents(np.array([1.0, 2.0, 2.0]), n_children=3)
    assert parents.tolist() == [[1, 1], [1, 2], [2, 2]]
    for bad in (0, 4, 1.5):
        with pytest.raises(ValueError, match=r"evolution\.top_n"):
            epc_top_n_parents(np.array([1.0, 2.0, 3.0]), n_children=3, top_n=bad)


def test_best_agent_never_mutated_and_sources_strictly_better() -> None:
    meta = np.random.default_rng(2024)
    for seed in range(300):
        n = int(meta.integers(1, 10))
        rewards = np.round(meta.normal(size=n), 1)  # rounding creates ties
        mu = float(meta.choice([0.25, 0.5, 1.0]))
        sources, reps = reward_guided_mutation(rewards, mu, np.random.default_rng(seed))
        assert sources.shape == (n,) and np.issubdtype(sources.dtype, np.integer)
        for i in np.flatnonzero(rewards == rewards.max()):
            assert sources[i] == i
        changed = np.flatnonzero(sources != np.arange(n))
        assert sorted(r.position for r in reps) == changed.tolist()
        for rep in reps:
            assert isinstance(rep, Replacement)
            assert rewards[rep.source] > rewards[rep.position]
            assert sources[rep.position] == rep.source and rep.source in rep.candidates
            assert set(rep.candidates) == set(np.flatnonzero(rewards > rewards[rep.position]).tolist())
            assert rep.draw < mu


def test_mutation_prob_zero_is_identity() -> None:
    rewards = np.array([3.0, 1.0, 2.0, -4.0])
    for seed in range(20):
        sources, reps = reward_guided_mutation(rewards, 0.0, np.random.default_rng(seed))
        assert sources.tolist() == [0, 1, 2, 3] and reps == []


def test_mutation_prob_one_mutates_all_but_best() -> None:
    rewards = np.array([3.0, 1.0, 5.0, 2.0, -4.0])
    for seed in range(20):
        sources, reps = reward_guided_mutation(rewards, 1.0, np.random.default_rng(seed))
        assert sources[2] == 2
        assert sorted(r.position for r in reps) == [0, 1, 3, 4]
        assert all(rewards[sources[i]] > rewards[i] for i in (0, 1, 3, 4))


def test_mutation_candidate_choice_is_uniform() -> None:
    rewards = np.array([0.0, 1.0, 2.0, 3.0])
    rng = np.random.default_rng(5)
    n = 6000
    counts = np.zeros(4)
    for _ in range(n):
        sources, _ = reward_guided_mutation(rewards, 1.0, rng)
        counts[sources[0]] += 1
    p = 1 / 3
    assert counts[0] == 0
    assert np.all(np.abs(counts[1:] / n - p) < 5 * np.sqrt(p * (1 - p) / n))


def test_mutation_same_seed_same_decisions_and_bad_inputs() -> None:
    rewards = np.array([0.2, -1.0, 0.7, 0.1, 0.0])
    a = reward_guided_mutation(rewards, 0.5, np.random.default_rng(11))
    b = reward_guided_mutation(rewards, 0.5, np.random.default_rng(11))
    assert np.array_equal(a[0], b[0]) and a[1] == b[1]
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match=r"evolution\.mutation_prob"):
            reward_guided_mutation(rewards, bad, np.random.default_rng(0))
    with pytest.raises(ValueError, match="agent_rewards"):
        reward_guided_mutation(np.array([]), 0.5, np.random.default_rng(0))


def test_child_lineage_order() -> None:
    lineage = child_lineage((2, 0), np.array([0, 0, 2]), np.array([1, 1, 2]))
    assert len(lineage) == 6
    assert lineage == (
        AgentOrigin(2, 0),
        AgentOrigin(2, 0),
        AgentOrigin(2, 2),
        AgentOrigin(0, 1),
        AgentOrigin(0, 1),
        AgentOrigin(0, 2),
    )


def _population(seed: int, k: int = 3, n: int = 3) -> tuple[np.ndarray, list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    agent_rewards = [rng.normal(size=n) for _ in range(k)]
    return np.array([fitness(r) for r in agent_rewards]), agent_rewards


def test_breed_edpc_structure_and_determinism() -> None:
    fits, agent_rewards = _population(0)
    kwargs = {"method": "proportionate", "mutate": True, "mutation_prob": 0.5, "alpha": 3.0}
    lineage, record = breed(fits, agent_rewards, rng=np.random.default_rng(42), **kwargs)
    lineage2, record2 = breed(fits, agent_rewards, rng=np.random.default_rng(42), **kwargs)
    assert lineage == lineage2 and record == record2 and record.to_dict() == record2.to_dict()
    assert isinstance(record, BreedRecord) and len(lineage) == 3 and record.lineage == tuple(lineage)
    for k, child in enumerate(lineage):
        pa, pb = record.selection.parents[k]
        assert len(child) == 6
        assert all(o.parent == pa for o in child[:3]) and all(o.parent == pb for o in child[3:])
        for slot, parent, origins in ((0, pa, child[:3]), (1, pb, child[3:])):
            replaced = {r.position: r.source for r in record.replacements[k][slot]}
            for pos, origin in enumerate(origins):
                assert origin.agent == replaced.get(pos, pos)
                assert agent_rewards[parent][origin.agent] >= agent_rewards[parent][pos]
    assert json.loads(json.dumps(record.to_dict())) == record.to_dict()


def test_breed_mutates_each_slot_freshly() -> None:
    fits = np.array([1.0, 0.0])
    agent_rewards = [np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0]), np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])]
    seen_different = False
    for seed in range(50):
        lineage, _ = breed(
            fits,
            agent_rewards,
            method="top_n",
            top_n=1,
            mutate=True,
            mutation_prob=0.5,
            alpha=3.0,
            rng=np.random.default_rng(seed),
        )
        seen_different |= any(child[:6] != child[6:] for child in lineage)
    assert seen_different


def test_breed_without_mutation_is_epc() -> None:
    fits, agent_rewards = _population(1)
    lineage, record = breed(
        fits, agent_rewards, method="top_n", mutate=False, mutation_prob=0.25, alpha=3.0, rng=np.random.default_rng(0)
    )
    best, second = np.argsort(-fits, kind="stable")[:2]
    assert record.selection.parents == ((best, best), (best, second), (second, second))
    for (pa, pb), child in zip(record.selection.parents, lineage, strict=True):
        expected = [AgentOrigin(pa, i) for i in range(3)] + [AgentOrigin(pb, i) for i in range(3)]
        assert child == tuple(expected)
    assert all(slot == () for slots in record.replacements for slot in slots)
    assert record.to_dict()["selection"]["probabilities"] is None


def test_breed_bad_inputs() -> None:
    fits, agent_rewards = _population(2)
    common = {"mutate": True, "mutation_prob": 0.25, "alpha": 3.0, "rng": np.random.default_rng(0)}
    with pytest.raises(ValueError, match=r"evolution\.parent_selection"):
        breed(fits, agent_rewards, method="roulette", **common)
    with pytest.raises(ValueError, match="agent_rewards_per_individual"):
        breed(fits, agent_rewards[:2], method="proportionate", **common)
    with pytest.raises(ValueError, match=r"evolution\.mutation_prob"):
        breed(fits, agent_rewards, method="proportionate", **{**common, "mutation_prob": 2.0})
    with pytest.raises(ValueError, match=r"evolution\.selection_form"):
        breed(fits, agent_rewards, method="proportionate", form="absolute", **common)


def test_choose_output_never_picks_a_non_finite_individual() -> None:
    from edpc_ray.evolution import NonFiniteError, choose_output

    nan, inf = float("nan"), float("inf")
    rewards = [np.array([nan, 1.0]), np.array([2.0, 3.0]), np.array([9.0, inf]), np.array([5.0, 5.0])]
    choice = choose_output(rewards, [True, True, True, False])  # individual 3: finite rewards, NaN weights
    assert choice.best == 1 and choice.excluded == (0, 2, 3)
    assert np.argmax([r.mean() for r in rewards]) == 0  # what a plain argmax would have chosen
    assert choose_output([np.array([1.0]), np.array([1.0])], [True, True]).best == 0  # ties: lowest index
    with pytest.raises(NonFiniteError, match="all 2 individuals"):
        choose_output([np.array([nan]), np.array([1.0])], [True, False])
