"""The robustness report groups runs as the paper's Table I: noise rate x algorithm, mean over seeds."""

from __future__ import annotations

import math

from edpc_ray.evaluate import format_table, plot_noise_curves, robustness_table


def _runs():
    return [
        {
            "algorithm": "edpc",
            "noise_rate": 3.0,
            "n_agents": 12,
            "seed": "0",
            "test_reward": 50.0,
            "run_id": "a",
            "best_of": 3,
        },
        {
            "algorithm": "edpc",
            "noise_rate": 3.0,
            "n_agents": 12,
            "seed": "1",
            "test_reward": 54.0,
            "run_id": "b",
            "best_of": 3,
        },
        {
            "algorithm": "epc",
            "noise_rate": 3.0,
            "n_agents": 12,
            "seed": "0",
            "test_reward": 12.0,
            "run_id": "c",
            "best_of": 3,
        },
        {
            "algorithm": "maddpg",
            "noise_rate": 1.0,
            "n_agents": 12,
            "seed": "0",
            "test_reward": 2.0,
            "run_id": "d",
            "best_of": 1,
        },
    ]


def test_table_groups_by_noise_rate_and_algorithm(tmp_path):
    algorithms, rows, cells = robustness_table(_runs())
    assert algorithms == ["maddpg (best of 1)", "epc (best of 3)", "edpc (best of 3)"]  # the paper's column order
    assert rows == [(1.0, 12), (3.0, 12)]
    mean, std, n = cells[((3.0, 12), "edpc (best of 3)")]
    assert (mean, n) == (52.0, 2) and math.isclose(std, 2.0)
    text = format_table(_runs())
    assert "52.000 ± 2.000 (2)" in text and text.count("\n") == 4 and "maddpg (best of 1)" in text
    assert plot_noise_curves(_runs(), tmp_path / "r.png").stat().st_size > 1000
