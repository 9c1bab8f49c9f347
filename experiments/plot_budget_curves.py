"""Budget curves: greedy evaluation return against primitive env steps, one line per agent.

Reads ``runs.json`` files written by ``bench_skill_agents.py`` (each run evaluated at 25k, 50k,
100k, 200k ... primitive steps) and draws the mean over runs with the min-max band, plus
horizontal lines for fixed references (the LQR controller, planners)::

    python experiments/plot_budget_curves.py --out docs/images/budget_curves_hold.png \\
        --runs "SAC L1=experiments/results/skill_agents/sac_l1_hold_seed0/runs.json" ... \\
        --line "LQR controller=905"
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np


def main(argv: list[str] | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", nargs="+", required=True, metavar="LABEL=PATH[,PATH...]")
    parser.add_argument("--line", nargs="*", default=[], metavar="LABEL=VALUE")
    parser.add_argument("--title", default="CartPole-mod-hold")
    parser.add_argument("--ylabel", default="greedy evaluation return")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for spec in args.runs:
        label, _, paths = spec.partition("=")
        runs = [r for p in paths.split(",") for r in json.loads(pathlib.Path(p).read_text())["runs"]]
        budgets = sorted({c["budget"] for r in runs for c in r["curve"]})
        table = np.full((len(runs), len(budgets)), np.nan)
        for i, r in enumerate(runs):
            for c in r["curve"]:
                table[i, budgets.index(c["budget"])] = c["return"]
        mean = np.nanmean(table, axis=0)
        (line,) = ax.plot(budgets, mean, marker="o", label=f"{label} (n={len(runs)})")
        ax.fill_between(budgets, np.nanmin(table, axis=0), np.nanmax(table, axis=0), color=line.get_color(),
                        alpha=0.15)
    for spec in args.line:
        label, _, value = spec.partition("=")
        ax.axhline(float(value), ls="--", lw=1, color="k" if "controller" in label else "gray", label=label)
    ax.set_xscale("log")
    ax.set_xlabel("primitive env steps (log)")
    ax.set_ylabel(args.ylabel)
    ax.set_title(args.title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
