"""The paired retraining table of docs/upper-levels.md from the retrain7_*.json files beside this script.

    cd experiments/results/upper_levels/anchor && python retrain_table.py > retrain7.md
"""

import json
import pathlib

HERE = pathlib.Path(__file__).parent


def pct(x: float) -> str:
    return f"{100 * x:.0f}%"


print("| seed | level 2 at the start | weight 0: lowest / end | weight 1: lowest / end "
      "| level 3 at the start | weight 0: lowest / end | weight 1: lowest / end "
      "| level-2 / level-3 agreement, lowest: weight 0 | weight 1 |")
print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
for seed in range(5):
    runs = {}
    for w in (0, 1):
        path = HERE / f"retrain7_recipe_seed{seed}_w{w}.json"
        if path.exists():
            runs[w] = json.loads(path.read_text())["rows"]
    if len(runs) < 2:
        continue
    cells = [str(seed)]
    for level in (2, 3):
        key = f"level_{level}_success"
        cells.append(pct(runs[0][0][key]))
        for w in (0, 1):
            values = [r[key] for r in runs[w][1:]]
            cells.append(f"{pct(min(values))} / {pct(values[-1])}")
    for w in (0, 1):
        lows = []
        for level in (2, 3):
            values = [r.get(f"composition_anchor/level_{level}_agreement") for r in runs[w][1:]]
            values = [v for v in values if v is not None]
            lows.append(pct(min(values)) if values else "-")
        cells.append(" / ".join(lows))
    print("| " + " | ".join(cells) + " |")
