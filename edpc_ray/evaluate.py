"""Robustness report: the paper's Table I / II layout (noise rate x algorithm) from the MLflow runs."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

ORDER = ("maddpg", "r_maddpg", "epc", "ra_epc", "ra_epc_mutation", "edpc")  # Table I, then Table II's rows


def robustness_table(runs: list[dict[str, Any]]) -> tuple[list[str], list[tuple[float, int]], dict]:
    """(algorithms, (noise rate, N) rows, {(row, algorithm): (mean, std, n_seeds)}) of the test rewards.

    An algorithm's label carries how many individuals each of its numbers is the best of (``edpc (best of 3)``),
    so a best-of-3 is never read as one trained system (runs of one algorithm with different K stay apart).
    """
    groups: dict[tuple[tuple[float, int], str], list[float]] = defaultdict(list)
    for r in runs:
        label = f"{r['algorithm']} (best of {r.get('best_of', '?')})"
        groups[((r["noise_rate"], r["n_agents"]), label)].append(r["test_reward"])

    def order(name: str) -> tuple[int, str]:
        a = name.split(" ")[0]
        return (ORDER.index(a) if a in ORDER else len(ORDER), name)

    algorithms = sorted({a for _, a in groups}, key=order)
    rows = sorted({row for row, _ in groups})
    cells = {key: (float(np.mean(v)), float(np.std(v)), len(v)) for key, v in groups.items()}
    return algorithms, rows, cells


def format_table(runs: list[dict[str, Any]]) -> str:
    algorithms, rows, cells = robustness_table(runs)
    if not rows:
        return "no finished runs"
    head = f"{'noise rate':>10} {'agents':>6} " + " ".join(f"{a:>22}" for a in algorithms)
    lines = [head, "-" * len(head)]
    for row in rows:
        out = []
        for a in algorithms:
            if (row, a) in cells:
                mean, std, n = cells[(row, a)]
                out.append(f"{mean:9.3f} ±{std:6.3f} ({n})")
            else:
                out.append(f"{'-':>22}")
        lines.append(f"{row[0]:>10g} {row[1]:>6} " + " ".join(f"{c:>22}" for c in out))
    lines.append("mean ± std over (seeds) of test/mean_reward: T_o noise-free episodes of the set chosen on validation")
    return "\n".join(lines)


def algorithm_colour(label: str) -> str:
    """The same colour for an algorithm in every plot (its place in ORDER; others after them, by name)."""
    name = label.split(" ")[0]
    index = ORDER.index(name) if name in ORDER else len(ORDER) + sum(map(ord, name)) % (10 - len(ORDER))
    return f"C{index}"


def plot_noise_curves(runs: list[dict[str, Any]], path: Path) -> Path:
    """Test reward against noise rate, one line per algorithm (and final N)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    algorithms, rows, cells = robustness_table(runs)
    fig, ax = plt.subplots(figsize=(6, 4))
    for j, n in enumerate(sorted({n for _, n in rows})):
        for a in algorithms:
            pts = [(s, cells[((s, m), a)]) for s, m in rows if m == n and ((s, m), a) in cells]
            if pts:
                x = [s for s, _ in pts]
                y = np.array([c[0] for _, c in pts])
                e = np.array([c[1] for _, c in pts])
                ax.errorbar(x, y, yerr=e, marker="osD^v"[j % 5], capsize=3, color=algorithm_colour(a),
                            linestyle=("-", "--", ":", "-.")[j % 4], label=f"{a} (N={n})")  # fmt: skip
    ax.set(xlabel="noise rate sigma", ylabel="test reward (noise-free)", title="robustness to reward uncertainty")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path
