"""Is one code path's skill quality another's, in distribution? Permutation tests over seeds.

Usage::

    python experiments/compare_quality.py --old experiments/results/quality_10seeds/old_seed*.json \\
        --new experiments/results/quality_10seeds/new_seed*.json --markdown

Each input is a ``benchmarks/bench_train.py`` JSON (the current format or 26cfca9's) or a run directory's
``metrics.json`` (``sb3-hlsl train``, ``train_seeds``), so two option sweeps compare as well:
``--old sweep_a/seed_*/metrics.json --new sweep_b/seed_*/metrics.json``. Per metric of
the training-speed issue (success, median length and travel range of levels 2 and 3, on the
400-skill grid from reset) it runs three two-sided exact permutation tests of the seed labels
(exhaustive up to 500,000 splits, else 200,000 random ones;
:mod:`sb3_hlsl.evaluation.statistics`):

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
import json
import re
from pathlib import Path

from sb3_hlsl.evaluation.statistics import compare_groups, comparison_markdown

#: (name, level, key) of the metrics the speed issue asks to keep unchanged in distribution.
METRICS = (
    ("L2 success", "2", "success_rate"),
    ("L2 median length", "2", "median_length"),
    ("L2 travel range", "2", "travel_range"),
    ("L3 success", "3", "success_rate"),
    ("L3 median length", "3", "median_length"),
    ("L3 travel range", "3", "travel_range"),
)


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


def _by_seed(files: list[str]) -> dict[int, dict[str, dict[str, float]]]:
    out: dict[int, dict[str, dict[str, float]]] = {}
    for f in files:
        seed, metrics = load_metrics(f)
        if seed in out:
            raise ValueError(f"seed {seed} appears twice on one side ({f}); give each seed's result once")
        out[seed] = metrics
    return out


def compare(old_files: list[str], new_files: list[str], seed: int = 0) -> dict:
    """:func:`~sb3_hlsl.evaluation.statistics.compare_groups` of two lists of result files on :data:`METRICS`."""
    return compare_groups(_by_seed(old_files), _by_seed(new_files), METRICS, seed=seed)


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
    print(comparison_markdown(result) if args.markdown else json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
