"""Skill expressivity of trained models: the planner's return per level and task, as a share of the primitive planner.

For every model, :func:`sb3_hlsl.planning.skill_expressivity` on the hold (3 m) and go-to (+-10 m)
tasks, ``--episodes`` reset seeds each, plus the planner on the sparse travel task (to +-10 m) at
every level. Also times a full level-2 hold episode (the "seconds, not minutes" target).

    python experiments/bench_planner.py runs/sweep/seed_*/model.zip --out experiments/results/planner

Writes ``<out>/planner.json`` and ``<out>/planner.md`` (one row per model and level).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bench_downstream import machine


def main(argv: list[str] | None = None) -> None:
    import torch

    torch.set_num_threads(1)
    from sb3_hlsl import HLSL
    from sb3_hlsl.planning import SkillPlanner, expressivity_steps, hold_task, skill_expressivity, travel_task

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="+")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = {"command": " ".join(["python", *sys.argv]), "machine": machine(), "models": {}}
    travel = {}
    for sign in (+1, -1):
        planner = SkillPlanner.primitive(travel_task(10.0 * sign))
        run = planner.evaluate(args.episodes, 0)
        travel[f"{sign * 10:+d}"] = {"primitive_success": run.success_rate, "primitive_return": run.mean_return}
    results["travel_primitive"] = travel
    rows = ["| model | level | hold | goto+10 | goto-10 | travel +10 success | travel -10 success |",
            "|---|---|---|---|---|---|---|"]
    for path in args.models:
        model = HLSL.load(path, device="cpu")
        expr = skill_expressivity(model, n_episodes=args.episodes, seed=0)
        name = pathlib.Path(path).parent.name
        entry = {"expressivity": expr, "travel": {}}
        for level in range(1, model.n_levels + 1):
            steps = expressivity_steps(model.hierarchy, level)
            cells = {}
            for sign in (+1, -1):
                planner = SkillPlanner.for_level(model, level, travel_task(10.0 * sign), steps=steps)
                run = planner.evaluate(args.episodes, 0)
                cells[f"{sign * 10:+d}"] = run.success_rate
            entry["travel"][str(level)] = cells
            shares = expr["levels"][str(level)]
            rows.append(f"| {name} | {level} | " + " | ".join(
                f"{shares[t]:.0%} ({expr['tasks'][t]['levels'][str(level)]['return']:.0f})"
                for t in ("hold", "goto+10", "goto-10")) + f" | {cells['+10']:.0%} | {cells['-10']:.0%} |")
        start = time.perf_counter()
        SkillPlanner.for_level(model, 2, hold_task(3.0), steps=49).evaluate(1, 0)
        entry["level2_hold_episode_seconds"] = round(time.perf_counter() - start, 2)
        results["models"][path] = entry
        print("\n".join(rows[-model.n_levels:]), flush=True)
        (out / "planner.json").write_text(json.dumps(results, indent=1))
    prim = {t: next(iter(results["models"].values()))["expressivity"]["tasks"][t]["primitive_return"]
            for t in ("hold", "goto+10", "goto-10")}
    text = (f"`{results['command']}`\n\n{results['machine']}\n\nprimitive planner returns: "
            + ", ".join(f"{t} {v:.0f}" for t, v in prim.items())
            + f"; sparse travel success {travel}\n\n" + "\n".join(rows) + "\n")
    (out / "planner.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
