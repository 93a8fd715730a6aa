"""Derived seeds: fixed values (a stream is the same on every machine, Python and process: no ``hash``), distinct
and independent streams, and generators seeded exactly by them."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from edpc_ray.seeding import derive_seed, numpy_rng, torch_generator

# recorded values: changing derive_seed changes every run's numbers (and breaks skip-if-recorded comparisons)
PINNED = [
    ((0,), 2631537505891389924),
    ((7, "mutation", 1, 2), 5008960083111145165),
    ((5, "init"), 8801499012306780444),
    ((2**40, "validate", 3), 6093364342439889380),
]


@pytest.mark.parametrize(("args", "expected"), PINNED, ids=[repr(a) for a, _ in PINNED])
def test_derived_seeds_are_pinned(args: tuple[object, ...], expected: int) -> None:
    assert derive_seed(*args) == expected


def test_seeds_are_63_bit_and_distinct_over_many_streams() -> None:
    seeds = {derive_seed(root, "mutation", stage, k) for root in range(10) for stage in range(20) for k in range(50)}
    assert len(seeds) == 10 * 20 * 50
    assert all(0 <= s < 2**63 for s in seeds)


def test_root_path_and_order_all_name_the_stream() -> None:
    base = derive_seed(1, "a", "b")
    assert (
        len({base, derive_seed(1, "b", "a"), derive_seed(1, "ab"), derive_seed(2, "a", "b"), derive_seed(1, "a")}) == 5
    )
    assert derive_seed(1, 2) != derive_seed(2, 1)
    assert derive_seed(1, 2) == derive_seed(1, "2")  # path parts are named by their str()


def test_numpy_and_torch_generators_are_seeded_by_the_derived_seed() -> None:
    seed = derive_seed(3, "replay")
    assert np.array_equal(numpy_rng(3, "replay").random(8), np.random.default_rng(seed).random(8))
    g = torch_generator(seed)
    assert g.device == torch.device("cpu") and g.initial_seed() == seed
    assert torch.equal(torch.rand(8, generator=g), torch.rand(8, generator=torch.Generator().manual_seed(seed)))


def test_sibling_streams_are_independent() -> None:
    """Draws of streams that differ in one path part are uncorrelated (|r| within ~4 standard errors of 0)."""
    n = 20_000
    draws = np.stack([numpy_rng(0, "validate", k).standard_normal(n) for k in range(6)])
    corr = np.corrcoef(draws)
    off_diagonal = corr[~np.eye(6, dtype=bool)]
    assert np.abs(off_diagonal).max() < 4 / np.sqrt(n)
    a = torch.rand(n, generator=torch_generator(derive_seed(0, "world")))
    b = torch.rand(n, generator=torch_generator(derive_seed(0, "reward_noise")))
    assert abs(float(torch.corrcoef(torch.stack([a, b]))[0, 1])) < 4 / np.sqrt(n)
