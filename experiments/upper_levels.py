"""Issue 23's yardstick over groups of runs: per seed, the upper levels' expressivity and survival.

Reads the ``metrics.json`` and ``result.json`` that ``sb3-hlsl train`` writes into every run folder
(``level_L.expressivity`` is the planner's return as a share of the primitive planner's,
``level_L.repertoire.survival_reset`` the level's survival from reset on the repertoire probe's
starts, the goal's "survival from reset"; ``level_3.success_rate``, the grid's success from reset
the leaderboard shows, is printed beside it). One group per ``LABEL=FOLDER[,FOLDER...]``
argument; a folder may be a glob.

    python experiments/upper_levels.py "default=runs/sweep/seed_[0-3],runs/i23/base_seed4" \\
        "guard=runs/i23/guard_seed*" --json experiments/results/upper_levels/guard.json

Prints one markdown table per group (a row per seed) and the goals of issue 23 met per group:
level-2 hold >= 85% on every seed; level-3 hold >= 80% and +-10 m >= 70% on >= 4 of 5 seeds;
level-3 survival from reset >= 95%.
"""

from __future__ import annotations

import argparse
import glob
import json
import pathlib
import re
from typing import Any

#: (key, what, threshold) of issue 23's goals, per seed
GOALS = {
    "l2_hold": 0.85,
    "l3_hold": 0.80,
    "l3_goto": 0.70,
    "l3_survival": 0.95,
}


def log_result(log: pathlib.Path) -> dict[str, Any]:
    """Env steps and wall time of a single ``sb3-hlsl train --no-progress`` run from its log (``... > X.log``).

    The env steps are those of its last iteration line; the wall time that of ``/usr/bin/time -v``, if it ran under it.
    """
    if not log.exists():
        return {}
    text = log.read_text()
    steps = re.findall(r"env steps (\d+)", text)
    wall = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): (?:(\d+):)?(\d+):([\d.]+)", text)
    out: dict[str, Any] = {}
    if steps:
        out["env_steps"] = int(steps[-1])
    if wall:
        hours, minutes, seconds = int(wall.group(1) or 0), int(wall.group(2)), float(wall.group(3))
        out["wall_seconds"] = 3600 * hours + 60 * minutes + seconds
    return out


def gradient_steps(model_zip: pathlib.Path) -> int | None:
    """The VAE gradient steps the saved model's trainer took (the work beside the env steps)."""
    if not model_zip.exists():
        return None
    from sb3_hlsl import HLSL

    return int(HLSL.load(model_zip, device="cpu").trainer.gradient_steps)


def run_row(folder: pathlib.Path) -> dict[str, Any]:
    """The yardstick of one run folder (its metrics.json and result.json, else the log beside the folder)."""
    metrics = json.loads((folder / "metrics.json").read_text())
    if (folder / "result.json").exists():
        result = json.loads((folder / "result.json").read_text())
    else:
        result = log_result(folder.with_name(folder.name + ".log"))
    run = json.loads((folder / "run.json").read_text()) if (folder / "run.json").exists() else {}
    l2, l3 = metrics["level_2"], metrics["level_3"]
    e2, e3 = l2.get("expressivity") or {}, l3.get("expressivity") or {}
    goto = min(e3.get("goto+10", 0.0), e3.get("goto-10", 0.0))
    return {
        "folder": str(folder),
        "seed": run.get("seed", result.get("seed")),
        "l2_hold": e2.get("hold"),
        "l2_goto+10": e2.get("goto+10"),
        "l2_goto-10": e2.get("goto-10"),
        "l3_hold": e3.get("hold"),
        "l3_goto+10": e3.get("goto+10"),
        "l3_goto-10": e3.get("goto-10"),
        "l3_goto": goto,
        "l3_grid_success": l3["success_rate"],
        "l2_survival": l2["repertoire"]["survival_reset"],
        "l3_survival": l3["repertoire"]["survival_reset"],
        "l2_n_eff": l2["repertoire"]["n_eff"],
        "l3_n_eff": l3["repertoire"]["n_eff"],
        "l3_travel_range": l3.get("travel_range"),
        "env_steps": result.get("env_steps"),
        "gradient_steps": gradient_steps(folder / "model.zip"),
        "wall_minutes": None if result.get("wall_seconds") is None else result["wall_seconds"] / 60.0,
    }


def folders_of(spec: str) -> list[pathlib.Path]:
    out: list[pathlib.Path] = []
    for part in spec.split(","):
        matches = sorted(glob.glob(part)) or [part]
        out += [pathlib.Path(m) for m in matches if (pathlib.Path(m) / "metrics.json").exists()]
    return out


def goals_met(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """How many seeds meet each goal, and whether the group meets issue 23's contract."""
    count = {key: sum(1 for r in rows if (r[key] or 0.0) >= threshold) for key, threshold in GOALS.items()}
    n = len(rows)
    count["n_seeds"] = n
    count["contract"] = bool(
        n >= 5 and count["l2_hold"] == n and count["l3_hold"] >= n - 1 and count["l3_goto"] >= n - 1
        and count["l3_survival"] == n
    )
    return count


def pct(x: float | None) -> str:
    return "-" if x is None else f"{x:.0%}"


def table(label: str, rows: list[dict[str, Any]]) -> str:
    lines = [
        f"**{label}**",
        "",
        "| seed | L2 hold | L2 +10 / -10 | L3 hold | L3 +10 / -10 | L2 / L3 survival | L3 grid success "
        "| L2 / L3 N_eff | env steps | gradient steps | wall |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in sorted(rows, key=lambda r: r["seed"]):
        wall = "-" if r["wall_minutes"] is None else f"{r['wall_minutes']:.1f} min"
        steps = "-" if r["env_steps"] is None else f"{r['env_steps'] / 1e6:.1f}M"
        grads = "-" if r["gradient_steps"] is None else f"{r['gradient_steps']:,}"
        lines.append(
            f"| {r['seed']} | {pct(r['l2_hold'])} | {pct(r['l2_goto+10'])} / {pct(r['l2_goto-10'])} | "
            f"{pct(r['l3_hold'])} | {pct(r['l3_goto+10'])} / {pct(r['l3_goto-10'])} | "
            f"{pct(r['l2_survival'])} / {pct(r['l3_survival'])} | {pct(r['l3_grid_success'])} | "
            f"{r['l2_n_eff']:.1f} / {r['l3_n_eff']:.1f} | "
            f"{steps} | {grads} | {wall} |"
        )
    g = goals_met(rows)
    lines += [
        "",
        f"seeds meeting: L2 hold >= 85%: {g['l2_hold']}/{g['n_seeds']}; L3 hold >= 80%: {g['l3_hold']}/{g['n_seeds']}; "
        f"L3 +-10 m >= 70%: {g['l3_goto']}/{g['n_seeds']}; L3 survival >= 95%: {g['l3_survival']}/{g['n_seeds']}; "
        f"issue 23's contract: {'met' if g['contract'] else 'not met'}",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("groups", nargs="+", metavar="LABEL=FOLDER[,FOLDER...]")
    parser.add_argument("--json", help="write the rows and goal counts here")
    args = parser.parse_args(argv)
    out: dict[str, Any] = {}
    for spec in args.groups:
        if "=" not in spec:
            parser.error(f"{spec!r}: give a group as LABEL=FOLDER[,FOLDER...]")
        label, folders = spec.split("=", 1)
        paths = folders_of(folders)
        if not paths:
            parser.error(f"group {label!r}: no run folder with a metrics.json in {folders!r}")
        rows = [run_row(p) for p in paths]
        out[label] = {"rows": rows, "goals": goals_met(rows)}
        print(table(label, rows), end="\n\n")
    if args.json:
        pathlib.Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
