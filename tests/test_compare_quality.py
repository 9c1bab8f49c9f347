"""sb3_hlsl.evaluation.statistics: the permutation tests that decide whether a code change moved skill quality.

The result-file reading of ``experiments/compare_quality.py`` and ``experiments/composition_drops.py``
is checked here too, on the scripts themselves.
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from sb3_hlsl.evaluation.statistics import (
    compare_groups,
    comparison_markdown,
    expected_outside,
    holm,
    label_splits,
    midranks,
    permutation_tests,
    rank_sum_p,
)

_EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def _load(name: str):  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location(name, _EXPERIMENTS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


cq = _load("compare_quality")


def test_holm_matches_a_worked_example() -> None:
    # sorted 0.01, 0.03, 0.04 -> 3 x 0.01, max(0.03, 2 x 0.03), max(0.06, 1 x 0.04)
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])


def test_midranks_share_ties_and_the_expected_range_count() -> None:
    assert midranks(np.array([3.0, 1.0, 3.0, 2.0])).tolist() == [3.5, 1.0, 3.5, 2.0]
    assert expected_outside(3, 10) == pytest.approx(5.0)  # half of the new values, with three old ones


def test_compare_groups_works_on_in_memory_metrics() -> None:
    old = {s: {"3": {"success_rate": 0.9 + 0.01 * s}} for s in range(5)}
    new = {s: {"3": {"success_rate": 0.1 + 0.01 * s}} for s in range(5, 10)}
    result = compare_groups(old, new, [("L3 success", "3", "success_rate")], alpha=0.05)
    assert result["old_seeds"] == [0, 1, 2, 3, 4] and result["new_seeds"] == [5, 6, 7, 8, 9]
    assert result["rejected"] == ["L3 success"]
    assert "family-wise 5%" in comparison_markdown(result)


def test_fully_separated_groups_get_the_exact_smallest_location_p() -> None:
    old, new = np.arange(5.0), np.arange(5.0) + 100
    result = permutation_tests(old, new, np.random.default_rng(0))
    # only the real split and its mirror are as extreme: 2 of C(10, 5)
    assert result["p_location"] == pytest.approx(2 / math.comb(10, 5))
    assert result["outside"] == 5
    # all five new values lie outside the old range whenever the old ones are 5 consecutive ranks: 6 splits
    assert result["p_outside"] == pytest.approx(6 / math.comb(10, 5))


def test_same_values_are_no_evidence_of_change() -> None:
    values = np.array([1.0, 2.0, 3.0, 5.0, 8.0])
    result = permutation_tests(values, values.copy(), np.random.default_rng(0))
    assert result["p_location"] == 1.0
    assert result["p_spread"] == 1.0
    assert result["outside"] == 0 and result["p_outside"] == 1.0


def test_a_wider_spread_around_the_same_median_is_seen_by_the_spread_test_only() -> None:
    old = np.array([9.8, 9.9, 10.0, 10.1, 10.2, 9.85, 10.15, 9.95])
    new = np.array([1.0, 5.0, 10.0, 15.0, 19.0, 3.0, 17.0, 10.05])
    result = permutation_tests(old, new, np.random.default_rng(0))
    assert result["p_spread"] < 0.01
    assert result["p_location"] > 0.5


def test_random_splits_beyond_the_exhaustive_limit() -> None:
    limits = {"exhaustive_limit": 10, "random_splits": 5000}
    masks = label_splits(10, 5, np.random.default_rng(0), **limits)
    assert masks.shape == (5000, 10) and (masks.sum(axis=1) == 5).all()
    result = permutation_tests(np.arange(5.0), np.arange(5.0) + 100, np.random.default_rng(0), **limits)
    assert result["p_location"] < 0.03


def _write(path: Path, seed: int, l2: float, l3: float, old_format: bool) -> str:
    metrics = {str(level): {"success_rate": s, "median_length": 70.0 * (1 + 6 * (level == 3)), "travel_range": 10 * s}
               for level, s in ((2, l2), (3, l3))}
    data = {"phases": [{"metrics": metrics}]} if old_format else {"seed": seed, "metrics": metrics}
    path.write_text(json.dumps(data))
    return str(path)


def test_compare_reads_both_json_formats_and_names_the_rejected_metrics(tmp_path: Path) -> None:
    old = [_write(tmp_path / f"old_seed{s}.json", s, 0.9 + 0.01 * s, 0.9, True) for s in range(6)]
    new = [_write(tmp_path / f"new_seed{s}.json", s, 0.9 + 0.01 * s, 0.1 + 0.01 * s, False) for s in range(6)]
    result = cq.compare(old, new)
    assert result["old_seeds"] == result["new_seeds"] == list(range(6))
    assert result["rejected"] == ["L3 success", "L3 travel range"]
    assert "L3 success" in comparison_markdown(result)


def test_run_directory_metrics_take_the_training_seed_from_run_json(tmp_path: Path) -> None:
    run = tmp_path / "sweep" / "anything"
    run.mkdir(parents=True)
    (run / "run.json").write_text(json.dumps({"seed": 7}))
    level = {"success_rate": 0.5, "median_length": 70.0, "travel_range": 3.0}
    (run / "metrics.json").write_text(json.dumps({"seed": 0, "level_1": level, "level_2": level, "level_3": level}))
    seed, metrics = cq.load_metrics(str(run / "metrics.json"))
    assert seed == 7 and metrics["3"]["travel_range"] == 3.0


def test_a_seed_given_twice_is_a_clear_error(tmp_path: Path) -> None:
    files = [_write(tmp_path / f"copy{i}_seed3.json", 3, 0.9, 0.9, False) for i in range(2)]
    with pytest.raises(ValueError, match="seed 3 appears twice"):
        cq.compare(files, files[:1])


def test_rank_sum_is_exact_and_one_sided() -> None:
    old, new = np.array([0.24, 0.26, 0.01, 0.08]), np.array([0.90, 0.32, 0.27, 0.55])
    one_sided, two_sided = rank_sum_p(old, new)
    assert one_sided == pytest.approx(1 / math.comb(8, 4))
    assert two_sided == pytest.approx(2 / math.comb(8, 4))
    reverse, _ = rank_sum_p(new, old)
    assert reverse == 1.0  # the other direction is not evidence of a larger drop


def test_composition_drops_needs_phase_checkpoints(tmp_path: Path) -> None:
    drops = _load("composition_drops")
    with pytest.raises(FileNotFoundError, match=r"no checkpoints/phase_XX_levelL\.zip"):
        drops.run_drops(str(tmp_path), None)
