"""Best / final fractions per (seed, N, sigma) from ``bench learn`` logs, and their mean +- s.e. over seeds.

usage: python THIS.py LOG [LOG ...]
  Recomputes each check's fraction from its printed score (one decimal) and the cell's random and scripted scores,
  so figures can differ from the bench's own table in the third decimal.
"""

import re
import statistics
import sys
from pathlib import Path

HEADER = re.compile(r"seed (\d+) N=(\d+) sigma=(\S+): random (\S+), scripted (\S+);")
CHECK = re.compile(r"seed (\d+) N=(\d+) sigma=(\S+):\s+(\d+) updates .* score\s+(\S+)\s+fraction.*mode\s+(\S+)")

cells: dict[tuple[int, int, str], tuple[float, float, list[float], list[float]]] = {}
for path in sys.argv[1:]:
    for line in Path(path).read_text().splitlines():
        if m := HEADER.search(line):
            cells[(int(m[1]), int(m[2]), m[3])] = (float(m[4].rstrip(",")), float(m[5]), [], [])
        elif m := CHECK.search(line):
            _, _, scores, modes = cells[(int(m[1]), int(m[2]), m[3])]
            scores.append(float(m[5]))
            modes.append(float(m[6]))
best_of = {}
for key, (random, scripted, scores, modes) in sorted(cells.items()):
    fractions = [(x - random) / (scripted - random) for x in scores]
    best, final = max(fractions), sum(fractions[-3:]) / 3
    best_of[key] = best
    print(f"seed {key[0]} N={key[1]} sigma={key[2]}: best {best:.3f} final {final:.3f} final/best {final / best:.3f} "
          f"mode best {max(modes):.2f} ({len(fractions)} checks)")  # fmt: skip
for n, sigma in sorted({(n, sigma) for _, n, sigma in best_of}):
    values = [b for (_, n2, s2), b in best_of.items() if (n2, s2) == (n, sigma)]
    if len(values) > 1:
        error = statistics.stdev(values) / len(values) ** 0.5
        print(f"N={n} sigma={sigma}: mean best {statistics.mean(values):.3f} ± {error:.3f} over {len(values)} seeds")
