"""What SkillWrapper's options do to what a level can express: the planner's hold return per option value.

The planner (``sb3_hlsl.planning``) is the cheap way to ask "can an agent with this action space
do the task at all?": seconds per setting instead of an RL run. For each model and level this
varies one wrapper option at a time, the others at their defaults:

- the decision interval (``skill_steps``): how many primitive steps a chosen skill runs;
- the latent scale (``latent_scale``): z = scale * a, the part of the latent square the box covers;
- interruption (``interrupt=ObservationBound(2, b)``): at 49 steps per decision, a skill ends early
  once the pole tilts past ``b`` rad, and the planner decides again from there (the column also
  gives the mean primitive steps per decision).

    python experiments/bench_wrapper_options.py runs/sweep/seed_*/model.zip --out experiments/results/wrapper_options

Writes ``<out>/options.json`` and ``<out>/options.md``: the hold return (3 reset seeds) as a share
of the primitive planner's.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bench_downstream import machine

STEPS = (7, 14, 21, 49)
SCALES = (1.0, 1.5, 2.326, 3.0)
TILTS = (0.05, 0.1, 0.2)  # rad; CartPole-mod falls at pi/4


def main(argv: list[str] | None = None) -> None:
    import torch

    torch.set_num_threads(1)
    from sb3_hlsl import HLSL
    from sb3_hlsl.planning import SkillPlanner, hold_task
    from sb3_hlsl.wrappers import DEFAULT_LATENT_SCALE, ObservationBound

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="+")
    parser.add_argument("--levels", nargs="+", type=int, default=[2, 3])
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    task = hold_task(3.0)
    base = SkillPlanner.primitive(task).evaluate(args.episodes, 0).mean_return
    results = {"command": " ".join(["python", *sys.argv]), "machine": machine(), "primitive_return": base,
               "models": {}}
    header = ("| model | level | " + " | ".join(f"every {s}" for s in STEPS) + " | "
              + " | ".join(f"scale {s:g}" for s in SCALES) + " | "
              + " | ".join(f"interrupt at tilt {b:g}" for b in TILTS) + " |")
    rows = [header, "|" + "---|" * (2 + len(STEPS) + len(SCALES) + len(TILTS))]
    for path in args.models:
        model = HLSL.load(path, device="cpu")
        name = pathlib.Path(path).parent.name
        entry: dict[str, dict[str, dict[str, float]]] = {}
        for level in args.levels:
            by_steps = {str(s): SkillPlanner.for_level(model, level, task, steps=s).evaluate(args.episodes, 0)
                        .mean_return / base for s in STEPS}
            by_scale = {f"{c:g}": SkillPlanner.for_level(model, level, task, steps=49,
                                                         latent_scale=DEFAULT_LATENT_SCALE if c == 2.326 else c)
                        .evaluate(args.episodes, 0).mean_return / base for c in SCALES}
            by_tilt: dict[str, dict[str, float]] = {}
            for b in TILTS:
                run = SkillPlanner.for_level(model, level, task, steps=49, interrupt=ObservationBound(2, b)).evaluate(
                    args.episodes, 0)
                by_tilt[f"{b:g}"] = {"share": run.mean_return / base, "steps_per_decision": sum(run.lengths)
                                     / run.decisions}
            entry[str(level)] = {"steps": by_steps, "latent_scale": by_scale, "interrupt_tilt": by_tilt}
            rows.append(f"| {name} | {level} | " + " | ".join(f"{v:.0%}" for v in by_steps.values()) + " | "
                        + " | ".join(f"{v:.0%}" for v in by_scale.values()) + " | "
                        + " | ".join(f"{v['share']:.0%} ({v['steps_per_decision']:.0f})" for v in by_tilt.values())
                        + " |")
            print(rows[-1], flush=True)
        results["models"][path] = entry
        (out / "options.json").write_text(json.dumps(results, indent=1))
    text = (f"`{results['command']}`\n\n{results['machine']}\n\nhold at 3 m, share of the primitive planner's "
            f"{base:.0f}; the scale columns at 49 steps per decision\n\n" + "\n".join(rows) + "\n")
    (out / "options.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
