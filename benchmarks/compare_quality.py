"""Is one code path's skill quality another's, in distribution? Permutation tests over seeds.

Usage::

    python benchmarks/compare_quality.py --old benchmarks/results/quality_10seeds/old_seed*.json \\
        --new benchmarks/results/quality_10seeds/new_seed*.json --markdown

Each input is a ``bench_train.py`` JSON (the current format or 26cfca9's) or a run directory's
``metrics.json`` (``sb3-hlsl train``, ``train_seeds``), so two option sweeps compare as well:
``--old sweep_a/seed_*/metrics.json --new sweep_b/seed_*/metrics.json``. Per metric of
the training-speed issue (success, median length and travel range of levels 2 and 3, on the
400-skill grid from reset) it runs three two-sided exact permutation tests of the seed labels
(exhaustive up to 500,000 splits, else 200,000 random ones):

- location: the Mann-Whitney rank sum (robust: one diverging seed is one rank);
- spread: Brown-Forsythe, the mean absolute deviation from each group's own median;
- "within the spread": how many new seeds fall outside the old seeds' [min, max], which is the
  issue's own criterion turned into a test. For continuous metrics and exchangeable seeds a new
  seed lands outside the range of ``n`` old ones with probability 2 / (n + 1), so with three old
  seeds half of all new values are expected outside even when nothing changed.

The location and spread p-values are Holm-corrected together (family-wise 5%). Nothing here
can show that two distributions are equal: a test that does not reject bounds how large a shift
these seeds could hide, which the printed median differences and ranges make visible.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import re
from pathlib import Path

import numpy as np

#: (name, level, key) of the metrics the speed issue asks to keep unchanged in distribution.
METRICS = (
    ("L2 success", "2", "success_rate"),
    ("L2 median length", "2", "median_length"),
    ("L2 travel range", "2", "travel_range"),
    ("L3 success", "3", "success_rate"),
    ("L3 median length", "3", "median_length"),
    ("L3 travel range", "3", "travel_range"),
)
EXHAUSTIVE_LIMIT = 500_000
RANDOM_SPLITS = 200_000


def load_metrics(path: str) -> tuple[int, dict[str, dict[str, float]]]:
    """(training seed, {level: metrics}) of one result file, whichever tool wrote it.

    ``bench_train.py`` JSONs (the current format with a top-level ``metrics``, or 26cfca9's with
    the metrics on the last phase row), or a run directory's ``metrics.json`` from ``sb3-hlsl
    train`` / ``train_seeds`` (``level_2``, ``level_3``; its ``seed`` is the evaluation's, so the
    training seed comes from the ``run.json`` beside it).
    """
    file = Path(path)
    data = json.loads(file.read_text())
    if "level_2" in data:
        metrics = {key.removeprefix("level_"): value for key, value in data.items() if key.startswith("level_")}
        run = file.parent / "run.json"
        seed = json.loads(run.read_text()).get("seed") if run.exists() else None
        name = file.parent.name
    else:
        metrics = data.get("metrics") or data["phases"][-1]["metrics"]
        seed, name = data.get("seed"), file.name
    if seed is None:
        match = re.search(r"seed_?(\d+)", name)
        if match is None:
            raise ValueError(f"{path}: cannot tell the training seed (no 'seed' field, run.json or seed_N in the name)")
        seed = int(match.group(1))
    return int(seed), metrics


def _splits(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """Boolean masks (S, n) of the label splits that put k of n values in the 'new' group."""
    if math.comb(n, k) <= EXHAUSTIVE_LIMIT:
        masks = np.zeros((math.comb(n, k), n), dtype=bool)
        for row, chosen in enumerate(itertools.combinations(range(n), k)):
            masks[row, list(chosen)] = True
        return masks
    order = np.argsort(rng.random((RANDOM_SPLITS, n)), axis=1)
    masks = np.zeros((RANDOM_SPLITS, n), dtype=bool)
    np.put_along_axis(masks, order[:, :k], True, axis=1)
    return masks


def _ranks(values: np.ndarray) -> np.ndarray:
    """Mid-ranks (ties share their average rank)."""
    order = np.argsort(values, kind="stable")
    ranks = np.empty(len(values))
    sorted_values = values[order]
    i = 0
    while i < len(values):
        j = i
        while j + 1 < len(values) and sorted_values[j + 1] == sorted_values[i]:
            j += 1
        ranks[order[i:j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return ranks


def _group_median_deviation(values: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """Brown-Forsythe statistic per split: mean |x - group median| of new minus that of old."""
    every = np.broadcast_to(values, masks.shape)
    k = int(masks[0].sum())
    new = every[masks].reshape(len(masks), k)  # (S, k), each row in its original order
    old = every[~masks].reshape(len(masks), len(values) - k)
    deviation = [np.abs(g - np.median(g, axis=1, keepdims=True)).mean(axis=1) for g in (new, old)]
    return deviation[0] - deviation[1]


def permutation_tests(old: np.ndarray, new: np.ndarray, rng: np.random.Generator) -> dict[str, float]:
    """Two-sided p-values of location, spread and the range count (see the module docstring)."""
    pooled = np.concatenate([old, new])
    masks = _splits(len(pooled), len(new), rng)
    observed = np.zeros(len(pooled), dtype=bool)
    observed[len(old):] = True
    masks = np.vstack([observed[None], masks])  # row 0 is the real labelling

    ranks = _ranks(pooled)
    rank_sum = masks @ ranks
    centre = len(new) * (len(pooled) + 1) / 2
    p_location = float(np.mean(np.abs(rank_sum[1:] - centre) >= abs(rank_sum[0] - centre) - 1e-9))

    spread = _group_median_deviation(pooled, masks)
    p_spread = float(np.mean(np.abs(spread[1:]) >= abs(spread[0]) - 1e-12))

    big = np.where(masks, -np.inf, pooled)  # the old group's values per split
    small = np.where(masks, np.inf, pooled)
    old_max, old_min = big.max(axis=1, keepdims=True), small.min(axis=1, keepdims=True)
    outside = (masks & ((pooled > old_max) | (pooled < old_min))).sum(axis=1)
    p_outside = float(np.mean(outside[1:] >= outside[0]))
    return {"p_location": p_location, "p_spread": p_spread, "outside": int(outside[0]), "p_outside": p_outside}


def holm(p_values: list[float]) -> list[float]:
    """Holm's step-down adjusted p-values (same order as given)."""
    order = np.argsort(p_values)
    adjusted = np.empty(len(p_values))
    running = 0.0
    for rank, index in enumerate(order):
        running = max(running, min(1.0, (len(p_values) - rank) * p_values[index]))
        adjusted[index] = running
    return adjusted.tolist()


def _by_seed(files: list[str]) -> dict[int, dict[str, dict[str, float]]]:
    out: dict[int, dict[str, dict[str, float]]] = {}
    for f in files:
        seed, metrics = load_metrics(f)
        if seed in out:
            raise ValueError(f"seed {seed} appears twice on one side ({f}); give each seed's result once")
        out[seed] = metrics
    return out


def compare(old_files: list[str], new_files: list[str], seed: int = 0) -> dict:
    old, new = _by_seed(old_files), _by_seed(new_files)
    rng = np.random.default_rng(seed)
    rows = []
    for name, level, key in METRICS:
        a = np.array([old[s][level][key] for s in sorted(old)], dtype=float)
        b = np.array([new[s][level][key] for s in sorted(new)], dtype=float)
        row = {"metric": name, "old": a.tolist(), "new": b.tolist(),
               "old_median": float(np.median(a)), "new_median": float(np.median(b)),
               "old_range": [float(a.min()), float(a.max())], "new_range": [float(b.min()), float(b.max())],
               "expected_outside": 2 * len(b) / (len(a) + 1)}
        row.update(permutation_tests(a, b, rng))
        rows.append(row)
    adjusted = holm([r["p_location"] for r in rows] + [r["p_spread"] for r in rows])
    for i, row in enumerate(rows):
        row["p_location_holm"], row["p_spread_holm"] = adjusted[i], adjusted[len(rows) + i]
    return {"old_seeds": sorted(old), "new_seeds": sorted(new), "rows": rows,
            "rejected": [r["metric"] for r in rows if min(r["p_location_holm"], r["p_spread_holm"]) < 0.05]}


def _fmt(metric: str, x: float) -> str:
    return f"{x:.1%}" if "success" in metric else f"{x:.1f}"


def markdown(result: dict) -> str:
    lines = [f"old seeds {result['old_seeds']}, new seeds {result['new_seeds']}", "",
             "| metric | old median [min, max] | new median [min, max] | p location (Holm) | "
             "p spread (Holm) | new outside old range (expected if unchanged) | p |",
             "|---|---|---|---:|---:|---:|---:|"]
    for r in result["rows"]:
        m = r["metric"]
        lines.append(
            f"| {m} | {_fmt(m, r['old_median'])} [{_fmt(m, r['old_range'][0])}, {_fmt(m, r['old_range'][1])}] | "
            f"{_fmt(m, r['new_median'])} [{_fmt(m, r['new_range'][0])}, {_fmt(m, r['new_range'][1])}] | "
            f"{r['p_location']:.3f} ({r['p_location_holm']:.3f}) | {r['p_spread']:.3f} ({r['p_spread_holm']:.3f}) | "
            f"{r['outside']} of {len(r['new'])} ({r['expected_outside']:.1f}) | {r['p_outside']:.3f} |")
    verdict = ", ".join(result["rejected"]) or "none"
    lines += ["", f"Rejected at family-wise 5% (Holm over location and spread): {verdict}."]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--old", nargs="+", required=True, help="result files of the baseline, one per seed")
    parser.add_argument("--new", nargs="+", required=True, help="result files of the candidate, one per seed")
    parser.add_argument("--json", type=str, default=None, help="write the full result here")
    parser.add_argument("--markdown", action="store_true", help="print a markdown table")
    args = parser.parse_args()
    result = compare(args.old, args.new)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    print(markdown(result) if args.markdown else json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
