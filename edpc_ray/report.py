"""The reproduction's report from run records alone (``results.py``): Table I, Table II and Fig. 3.

``python -m edpc_ray.main report --results results/<name>`` writes ``report.md`` (the tables, for the README) and
``fig3_N<n>.png`` (one per final N, one panel per sigma). The output depends only on the records: the same
records give the same bytes (no timestamps, no paths, sorted iteration, PNGs without software metadata).
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from edpc_ray.results import ZERO_SHOT_SCHEMA, load_records

# The paper's numbers (Table I: robustness evaluation; Table II: ablations at N = 12), transcribed from
# "Scalable Robust Multi-Agent Reinforcement Learning for Model Uncertainty", section V-C, Tables I and II.
# Keys: (sigma, N) -> algorithm -> mean reward over T_o = 1e4 noise-free episodes.
PAPER_TABLE_I: dict[tuple[float, int], dict[str, float]] = {
    (1.0, 6): {"maddpg": -1.923, "r_maddpg": -1.958, "epc": 37.775, "edpc": 49.461},
    (1.0, 12): {"maddpg": 2.235, "r_maddpg": 3.109, "epc": 50.591, "edpc": 54.986},
    (2.0, 6): {"maddpg": -3.051, "r_maddpg": -1.365, "epc": 18.631, "edpc": 33.339},
    (2.0, 12): {"maddpg": 0.417, "r_maddpg": 2.060, "epc": 36.101, "edpc": 45.262},
    (3.0, 6): {"maddpg": -3.252, "r_maddpg": -2.372, "epc": 0.430, "edpc": 37.410},
    (3.0, 12): {"maddpg": 0.199, "r_maddpg": 0.295, "epc": 12.618, "edpc": 52.755},
    (6.0, 6): {"maddpg": -5.823, "r_maddpg": -2.855, "epc": -3.796, "edpc": 39.016},
    (6.0, 12): {"maddpg": 0.507, "r_maddpg": -1.754, "epc": 7.751, "edpc": 54.151},
}
# Table II (N = 12): "Baseline (EPC)" = RA-MADDPG with EPC's curriculum, "+Reward-guided mutation",
# "+ ... +Reward-proportionate parent selection" (= EDPC, the same numbers as Table I's N = 12 EDPC column).
PAPER_TABLE_II: dict[tuple[float, int], dict[str, float]] = {
    (1.0, 12): {"ra_epc": 50.773, "ra_epc_mutation": 51.140, "edpc": 54.986},
    (2.0, 12): {"ra_epc": 42.669, "ra_epc_mutation": 52.721, "edpc": 45.262},
    (3.0, 12): {"ra_epc": 37.090, "ra_epc_mutation": 48.938, "edpc": 52.755},
    (6.0, 12): {"ra_epc": 31.893, "ra_epc_mutation": 39.013, "edpc": 54.151},
}
TABLE_I_ALGORITHMS = ("maddpg", "r_maddpg", "epc", "edpc")
TABLE_II_ALGORITHMS = ("ra_epc", "ra_epc_mutation", "edpc")
TABLE_II_LABELS = {
    "ra_epc": "Baseline (EPC): RA-MADDPG + EPC curriculum",
    "ra_epc_mutation": "+ reward-guided mutation",
    "edpc": "+ mutation + reward-proportionate selection (EDPC)",
}
PLOT_ORDER = ("maddpg", "r_maddpg", "epc", "ra_epc", "ra_epc_mutation", "edpc")


def mean_stderr(values: Iterable[float]) -> tuple[float, float, int]:
    """(mean, standard error of the mean, n) over seeds; s.e. is nan for one value."""
    v = np.asarray([x for x in values if x is not None], dtype=np.float64)
    if v.size == 0:
        return math.nan, math.nan, 0
    se = float(np.std(v, ddof=1) / math.sqrt(v.size)) if v.size > 1 else math.nan
    return float(v.mean()), se, int(v.size)


def _num(x: float, digits: int = 2) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _cell(values: list[float], paper: float | None) -> str:
    mean, se, n = mean_stderr(values)
    text = "–" if n == 0 else f"{_num(mean)} ± {_num(se)} (n={n})"
    return text + (f" · paper {paper:.3f}" if paper is not None else "")


def _group(records: list[dict[str, Any]]) -> dict[tuple[float, int, str], list[dict[str, Any]]]:
    groups: dict[tuple[float, int, str], list[dict[str, Any]]] = defaultdict(list)
    for r in records:
        groups[(float(r["noise_rate"]), int(r["n_agents"]), r["algorithm"])].append(r)
    for key in groups:
        groups[key].sort(key=lambda r: r["seed"])
    return groups


def _best_of(rs: list[dict[str, Any]]) -> str:
    ks = sorted({int(r["best_of"]) for r in rs})
    return "/".join(map(str, ks))


def _header_best_of(groups: dict, algorithms: Iterable[str]) -> list[str]:
    out = []
    for a in algorithms:
        rs = [r for (_, _, alg), v in groups.items() if alg == a for r in v]
        out.append(f"{a} (best of {_best_of(rs)})" if rs else a)
    return out


def table_i(records: list[dict[str, Any]]) -> str:
    """Rows sigma x N, columns the Table I algorithms present, and the random / scripted references per row."""
    groups = _group(records)
    algorithms = [a for a in TABLE_I_ALGORITHMS if any(alg == a for _, _, alg in groups)]
    rows = sorted({(s, n) for s, n, a in groups if a in algorithms})
    if not rows:
        return "_no Table I records_\n"
    head = ["σ", "N", *_header_best_of(groups, algorithms), "random", "scripted"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s, n in rows:
        cells = [f"{s:g}", str(n)]
        in_row = []
        for a in algorithms:
            rs = groups.get((s, n, a), [])
            in_row += rs
            cells.append(_cell([r["test"]["reward"] for r in rs], PAPER_TABLE_I.get((s, n), {}).get(a)))
        cells.append(_num(mean_stderr(r["reference"]["random"] for r in in_row)[0]))
        cells.append(_num(mean_stderr(r["reference"]["scripted"] for r in in_row)[0]))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def table_ii(records: list[dict[str, Any]]) -> str:
    """Per final N with ablation records: rows the Table II ablations, columns sigma."""
    groups = _group(records)
    ablation_ns = sorted({n for _, n, a in groups if a in ("ra_epc", "ra_epc_mutation")})
    if not ablation_ns:
        return "_no Table II records (algorithm ra_epc or ra_epc_mutation)_\n"
    blocks = []
    for n in ablation_ns:
        sigmas = sorted({s for s, m, a in groups if m == n and a in TABLE_II_ALGORITHMS})
        head = [f"N = {n}", *(f"σ = {s:g}" for s in sigmas)]
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for a in TABLE_II_ALGORITHMS:
            rs_all = [r for s in sigmas for r in groups.get((s, n, a), [])]
            label = f"{TABLE_II_LABELS[a]} (best of {_best_of(rs_all)})" if rs_all else TABLE_II_LABELS[a]
            cells = [label]
            for s in sigmas:
                rs = groups.get((s, n, a), [])
                cells.append(_cell([r["test"]["reward"] for r in rs], PAPER_TABLE_II.get((s, n), {}).get(a)))
            lines.append("| " + " | ".join(cells) + " |")
        blocks.append("\n".join(lines) + "\n")
    return "\n".join(blocks)


def fraction_table(records: list[dict[str, Any]]) -> str:
    """Mean fraction of the way from the random policy to the scripted reference, per (sigma, N) x algorithm."""
    groups = _group(records)
    algorithms = [a for a in PLOT_ORDER if any(alg == a for _, _, alg in groups)]
    rows = sorted({(s, n) for s, n, _ in groups})
    head = ["σ", "N", *algorithms]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s, n in rows:
        cells = [f"{s:g}", str(n)]
        for a in algorithms:
            mean, se, k = mean_stderr(r["fraction_of_scripted"] for r in groups.get((s, n, a), []))
            cells.append("–" if k == 0 else f"{_num(mean)} ± {_num(se)}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run_curve(record: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """A run's noise-free training reward against episodes in the run (stages concatenated): the mean over
    its individuals at each point; and the episode counts at which stages ended."""
    xs, ys, bounds, offset = [], [], [], 0
    for stage in record.get("curves", []):
        curves = [np.asarray(c, dtype=np.float64).reshape(-1, 3) for c in stage["individuals"] if c]
        if not curves:
            continue
        length = min(len(c) for c in curves)
        x = curves[0][:length, 0]
        y = np.mean([c[:length, 1] for c in curves], axis=0)
        xs.append(x + offset)
        ys.append(y)
        offset += int(stage["episodes"])
        bounds.append(offset)
    if not xs:
        return np.zeros(0), np.zeros(0), []
    return np.concatenate(xs), np.concatenate(ys), bounds[:-1]


def moving_average(x: np.ndarray, y: np.ndarray, window: float) -> np.ndarray:
    """Mean of y over the points with x in (x_i - window, x_i] (the paper: the previous 1e3 episodes)."""
    c = np.concatenate([[0.0], np.cumsum(y)])
    lo = np.searchsorted(x, x - window, side="right")
    hi = np.arange(1, x.size + 1)
    return (c[hi] - c[lo]) / (hi - lo)


def smooth_run(x: np.ndarray, y: np.ndarray, bounds: list[int], window: float) -> np.ndarray:
    """The moving average of one run's curve, restarted at every stage boundary (a child's first episodes are
    not averaged with its parents' last ones)."""
    stage = np.searchsorted(np.asarray(bounds, dtype=np.float64), x, side="left")
    out = np.empty_like(y)
    for s in np.unique(stage):
        idx = stage == s
        out[idx] = moving_average(x[idx], y[idx], window)
    return out


def plot_fig3(records: list[dict[str, Any]], n_agents: int, path: Path, window: float = 1000) -> Path:
    """Fig. 3 for one final N: one panel per sigma, one line per algorithm (mean over seeds of the moving
    average, within each stage, of the noise-free training reward), band: one standard deviation over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = _group([r for r in records if int(r["n_agents"]) == n_agents])
    sigmas = sorted({s for s, _, _ in groups})
    fig, axes = plt.subplots(1, len(sigmas), figsize=(4.2 * len(sigmas), 3.4), squeeze=False, sharey=True)
    colors = {a: f"C{i}" for i, a in enumerate(PLOT_ORDER)}
    for ax, s in zip(axes[0], sigmas, strict=True):
        bounds_drawn: set[int] = set()
        for a in sorted({a for sig, _, a in groups if sig == s}, key=_plot_rank):
            runs = [run_curve(r) for r in groups[(s, n_agents, a)]]
            runs = [r for r in runs if r[0].size]
            if not runs:
                continue
            grid = runs[0][0]
            smooth = np.array([np.interp(grid, x, smooth_run(x, y, b, window)) for x, y, b in runs])
            mean, std = smooth.mean(0), smooth.std(0)
            ax.plot(grid, mean, color=colors.get(a, "k"), lw=1.4, label=f"{a} ({len(runs)} seeds)")
            ax.fill_between(grid, mean - std, mean + std, color=colors.get(a, "k"), alpha=0.2, lw=0)
            for b in runs[0][2]:
                if b not in bounds_drawn:
                    bounds_drawn.add(b)
                    ax.axvline(b, color="0.5", lw=0.8, ls=":")
        ax.set(title=f"σ = {s:g}, N = {n_agents}", xlabel="training episodes (per individual)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    axes[0][0].set_ylabel(f"noise-free training reward\n(moving average, {window:g} episodes)")
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)
    return path


def _plot_rank(a: str) -> tuple[int, str]:
    return (PLOT_ORDER.index(a) if a in PLOT_ORDER else len(PLOT_ORDER), a)


def _schedules(records: list[dict[str, Any]]) -> str:
    """Which schedules the records come from (stage agents x episodes, K, T_m, T_o), one line each."""
    seen: dict[str, list[str]] = defaultdict(list)
    for r in records:
        c = r["config"]
        stages = " → ".join(f"{st['n_agents']}×{st['episodes']}" for st in r["stages"])
        key = (f"stages (agents×episodes) {stages}; K = {c['evolution']['population_size']}, "
               f"T_m = {c['evolution']['validation_episodes']} ({c['evolution']['validation_rewards']}), "
               f"T_o = {c['evolution']['test_episodes']}")  # fmt: skip
        if r["algorithm"] not in seen[key]:
            seen[key].append(r["algorithm"])
    return "\n".join(f"- {', '.join(sorted(a, key=_plot_rank))}: {k}" for k, a in sorted(seen.items())) + "\n"


def _commits(records: list[dict[str, Any]]) -> str:
    shas = sorted({(r.get("commit") or {}).get("sha", "unknown")[:10] for r in records})
    dirty = sum(1 for r in records if (r.get("commit") or {}).get("dirty"))
    return f"commits: {', '.join(shas)}" + (f" ({dirty} records from a modified work tree)" if dirty else "")


def zero_shot_table(folder: str | Path) -> str:
    """The ``evaluate --record`` files in ``<folder>/zero_shot/``: a saved set's score at each N, with references."""
    import json

    lines = ["| set | σ | N | learned ± s.e. | random | scripted | fraction |", "|---|---|---|---|---|---|---|"]
    for path in sorted((Path(folder) / "zero_shot").glob("*.json")):
        z = json.loads(path.read_text())
        if not isinstance(z, dict) or z.get("schema") != ZERO_SHOT_SCHEMA:
            continue
        for r in z["rows"]:
            played = ", mode" if z.get("actions") == "mode" else ""  # evaluate --actions mode: argmax actions
            lines.append(f"| {path.stem} ({z['set_size']} agents{played}) | {z['noise_rate']:g} | {r['n_agents']} | "
                         f"{_num(r['learned'])} ± {_num(r['learned_stderr'])} | {_num(r['random'])} | "
                         f"{_num(r['scripted'])} | {_num(r['fraction_of_scripted'])} |")  # fmt: skip
    return "\n".join(lines) if len(lines) > 2 else "_no zero-shot records (`evaluate --record`)_"


def _figure_links(figures: list[str]) -> list[str]:
    """Markdown image links of Fig. 3's PNGs (``.../fig3_N<n>.png``, as the markdown file sees them)."""
    return [f"![Fig. 3, N = {f.split('_N')[-1].split('.')[0]}]({f})\n" for f in figures]


def render_markdown(records: list[dict[str, Any]], figures: list[str], zero_shot: str = "") -> str:
    """The report's markdown: tables and figure links (relative to the report's folder)."""
    parts = [
        "## Table I: robustness (noise-free test reward of the chosen set)\n",
        "Mean ± standard error over seeds (n = seeds) of each run's test reward: the mean per-agent episode reward"
        " over T_o noise-free episodes of the agent set chosen on validation episodes; the header says how many"
        " individuals each number is the best of. `paper` is the paper's Table I value. random / scripted: the"
        " uniform-random policy and the scripted reference on the same test games (mean over the row's runs).\n",
        table_i(records),
        "## Table II: diversity-maintaining methods (ablations)\n",
        table_ii(records),
        "## Fraction of the way from random to scripted\n",
        fraction_table(records),
        "## Fig. 3: learning curves\n",
        "Noise-free reward of the training episodes (mean over a run's individuals; exploration on) against"
        " episodes per individual, moving average within each stage; band: ± one standard deviation over seeds;"
        " dotted: stage boundaries.\n",
        *_figure_links(figures),
        *(
            [
                "## Zero-shot scale-up\n",
                "A saved set at larger N (game agent i is set agent i mod K), noise-free, with"
                " random and scripted on the same games (`evaluate --record`).\n",
                zero_shot,
            ]
            if zero_shot
            else []
        ),
        "## Runs\n",
        f"{len(records)} records; {_commits(records)}.\n",
        _schedules(records),
    ]
    return "\n".join(p.rstrip("\n") + "\n" for p in parts)


def render_report(results: str | Path, out: str | Path, window: float = 1000) -> dict[str, Path]:
    """Render the report of the records in ``results`` into ``out``; returns {"markdown": path, "fig3_N<n>": ...}."""
    records = load_records(results)
    if not records:
        raise FileNotFoundError(f"no run records in {results}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    figures = []
    for n in sorted({int(r["n_agents"]) for r in records}):
        if any(r.get("curves") for r in records if int(r["n_agents"]) == n):
            name = f"fig3_N{n}.png"
            written[name[:-4]] = plot_fig3(records, n, out / name, window)
            figures.append(name)
    md = out / "report.md"
    md.write_text(render_markdown(records, figures, zero_shot_table(results)))
    written = {"markdown": md, **written}
    return written


def readme_markers(results: str | Path) -> tuple[str, str]:
    """The comment lines that fence the generated results block of ``results`` in a markdown file."""
    results = Path(results).as_posix()
    return (f"<!-- generated by: python -m edpc_ray.main report --results {results} --readme; begin -->",
            f"<!-- generated by: python -m edpc_ray.main report --results {results} --readme; end -->")  # fmt: skip


def readme_block(records: list[dict[str, Any]], figures: list[str]) -> str:
    """Tables I and II, the fractions and Fig. 3's links (``figures``: paths as the markdown file sees them): what
    ``report --readme`` puts between the markers, the same cells as ``report.md``."""
    parts = [
        "**Table I** (noise-free test reward per agent and episode, mean ± s.e. over seeds, the paper's value beside"
        " each cell; random and scripted on the same test games):\n",
        table_i(records),
        "**Table II** (the ablations):\n",
        table_ii(records),
        "**Fraction of the way from random to scripted:**\n",
        fraction_table(records),
        *_figure_links(figures),
    ]
    return "\n".join(p.rstrip("\n") + "\n" for p in parts)


def update_readme(path: str | Path, results: str | Path, figures: list[str]) -> bool:
    """Replace the block between ``readme_markers(results)`` in ``path`` with ``readme_block``; returns whether
    the file changed. The markers must be there (once each, begin before end): nothing is inserted elsewhere."""
    path = Path(path)
    text = path.read_text()
    begin, end = readme_markers(results)
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise ValueError(f"{path} must hold the lines {begin!r} and {end!r} once each, in that order")
    head, rest = text.split(begin + "\n", 1)
    _, tail = rest.split(end, 1)
    new = f"{head}{begin}\n{readme_block(load_records(results), figures)}{end}{tail}"
    if new != text:
        path.write_text(new)
    return new != text
