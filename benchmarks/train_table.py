"""One table of finished runs: training cost from ``bench_train.py``'s JSON, skills from ``sb3-hlsl report``.

Usage::

    python benchmarks/train_table.py benchmarks/results/mujoco/hopper_held_seed{0,1,2} --md out.md

Each argument is a run's stem ``S``: ``S.json`` (bench_train.py ``--json``) and ``S_report/metrics.json``
(``sb3-hlsl report ... --out S_report``). Per run and level it prints what the continuous-control
issue asks for: the training wall and env steps, the grid success after each of the level's phases
(where a level breaks during the schedule, not only whether it ends broken), and the final skills'
survival, median length, N_eff (chance 1.0), posterior spread Var(mu) and METRA's cell coverage
beside random actions' over the same steps. A missing report leaves its columns blank.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def _load(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.exists() else None


def rows_of(stem: Path) -> list[dict[str, Any]]:
    """One dict per level of the run whose files start with ``stem``."""
    train = _load(stem.with_name(stem.name + ".json"))
    report = _load(stem.with_name(stem.name + "_report") / "metrics.json")
    if train is None and report is None:
        raise SystemExit(f"{stem}: neither {stem.name}.json nor {stem.name}_report/metrics.json exists")
    n_levels = int(report["n_levels"]) if report else len(train["metrics"]) if train else 0
    rows = []
    for level in range(1, n_levels + 1):
        row: dict[str, Any] = {"run": stem.name, "level": level}
        if train is not None:
            row["wall_min"] = train["total_s"] / 60
            row["env_steps_M"] = train["env_steps"] / 1e6
            row["phases"] = "/".join(
                f"{100 * p['level_metrics']['success_rate']:.0f}" for p in train["phases"] if p["level"] == level
            )
        if report is not None:
            m = report[f"level_{level}"]
            rep, cov = m.get("repertoire", {}), m.get("coverage", {})
            row.update(
                success=m["success_rate"], median_length=m["median_length"], horizon=m["horizon"],
                n_eff=rep.get("n_eff"), mu_var=max(rep.get("mu_var_0", 0.0), rep.get("mu_var_1", 0.0)),
                cells=cov.get("cells"), random_cells=cov.get("random_cells"), ratio=cov.get("ratio"),
            )
        rows.append(row)
    return rows


def markdown(rows: list[dict[str, Any]]) -> str:
    def cell(row: dict[str, Any], key: str, fmt: str) -> str:
        value = row.get(key)
        return "" if value is None else format(value, fmt)

    lines = [
        "| run | level | wall (min) | env steps (M) | grid success after each phase (%) | survives horizon | "
        "median length | N_eff of 16 | max Var(mu) | cells | random cells | ratio |",
        "|---|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        first = r["level"] == 1
        lines.append(
            f"| {r['run'] if first else ''} | {r['level']} | {cell(r, 'wall_min', '.1f') if first else ''} | "
            f"{cell(r, 'env_steps_M', '.1f') if first else ''} | {r.get('phases', '')} | "
            f"{cell(r, 'success', '.0%')} | {cell(r, 'median_length', '.0f')} | {cell(r, 'n_eff', '.1f')} | "
            f"{cell(r, 'mu_var', '.3f')} | {cell(r, 'cells', 'd')} | {cell(r, 'random_cells', 'd')} | "
            f"{cell(r, 'ratio', '.1f')} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("stems", nargs="+", type=Path, help="run stems: STEM.json and STEM_report/metrics.json")
    parser.add_argument("--md", type=Path, default=None, help="also write the table to this file")
    args = parser.parse_args()
    table = markdown([row for stem in args.stems for row in rows_of(stem)])
    print(table)
    if args.md is not None:
        args.md.write_text(table + "\n")


if __name__ == "__main__":
    main()
