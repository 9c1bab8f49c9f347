"""The run report: skill metrics per level as ``metrics.json`` and ``report.md``, with the atlas and latent maps.

``sb3-hlsl train`` writes it at the end of a run and ``sb3-hlsl report`` rewrites it for any saved
model, so both go through :func:`write_report`. Every level is measured the way the trainer's skill
selection scores it (one argmax rollout per grid skill from reset, the level's full horizon; see
:mod:`~sb3_hlsl.training.diagnostics`): the numbers in the report are comparable to the
``metrics/level_L/*`` curves in TensorBoard. The same rollouts give the level's latent map, so each
level is rolled out once on the metrics grid and once on the (smaller) atlas grid.

``metrics.json`` is the machine-readable part (for scripts comparing seeds or runs); ``report.md``
the human-readable one: a table with a row per level, then each level's pictures. If Matplotlib is
missing the pictures are skipped (and the report says so) rather than losing the numbers.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import pathlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from gymnasium.error import DependencyNotInstalled

from sb3_hlsl.envs.batch import make_batch_env
from sb3_hlsl.envs.descriptor import EnvDescriptor, env_descriptor
from sb3_hlsl.evaluation.atlas import (
    DEFAULT_ATLAS_POINTS,
    atlas_rollouts,
    level_latent_map,
    level_skill_map,
    save_png,
    skill_atlas_image,
)
from sb3_hlsl.evaluation.coverage import state_coverage
from sb3_hlsl.evaluation.repertoire import ProbeConfig, repertoire_metrics
from sb3_hlsl.evaluation.score import SCORE_FORMULA, selection_score
from sb3_hlsl.model.hierarchy import SkillHierarchy
from sb3_hlsl.sampling.data import TrajectoryBatch
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.sampling.selection import latent_grid
from sb3_hlsl.training.diagnostics import DEFAULT_GRID_POINTS, SkillMetrics, skill_metrics

__all__ = [
    "LEVEL_KEYS",
    "REPERTOIRE_COLUMNS",
    "Report",
    "aligned_table",
    "evaluate_level",
    "expressivity_table",
    "markdown_report",
    "metrics_table",
    "write_report",
]

#: the per-level entries of metrics.json, in table order (travel entries are null without a cart position)
LEVEL_KEYS = (
    "success_rate",
    "median_length",
    "mean_length",
    "travel_range",
    "travel_std",
    "travel_min",
    "travel_max",
    "n_skills",
    "horizon",
)
_HEADERS = {
    "success_rate": "success",
    "median_length": "median len",
    "mean_length": "mean len",
    "travel_range": "travel range",
    "travel_std": "travel std",
    "travel_min": "travel min",
    "travel_max": "travel max",
    "n_skills": "skills",
    "horizon": "horizon",
}


#: the repertoire table's columns: (header, key of metrics.json's level_L.repertoire, format)
REPERTOIRE_COLUMNS = (
    ("N_eff", "n_eff", "{:.1f}"),
    ("chance", "n_eff_chance", "{:.1f}"),
    ("Var(mu) 0", "mu_var_0", "{:.3f}"),
    ("Var(mu) 1", "mu_var_1", "{:.3f}"),
    ("sigma 0", "sigma_mean_0", "{:.2f}"),
    ("sigma 1", "sigma_mean_1", "{:.2f}"),
    ("survive reset", "survival_reset", "{:.0%}"),
    ("survive warm", "survival_warm", "{:.0%}"),
    ("chained", "chain_length", "{:.0f}"),
    ("consistency", "consistency", "{:.2f}"),
    ("hold still", "hold_still_best", "{:.0%}"),
    ("cruise -1", "cruise_-1.0", "{:.0%}"),
    ("cruise +1", "cruise_+1.0", "{:.0%}"),
)


@dataclass
class Report:
    """What :func:`write_report` produced.

    :param metrics: the content of ``metrics.json``.
    :param metrics_path: ``metrics.json``.
    :param markdown_path: ``report.md``.
    :param images: level -> {"atlas": path, "latent_map": path, "skill_map": path} of the pictures written.
    :param notes: problems that did not stop the report (e.g. Matplotlib missing).
    """

    metrics: dict[str, Any]
    metrics_path: pathlib.Path
    markdown_path: pathlib.Path
    images: dict[int, dict[str, pathlib.Path]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def evaluate_level(
    hierarchy: SkillHierarchy,
    level: int,
    env_id: str,
    grid_points: int = DEFAULT_GRID_POINTS,
    seed: int = 0,
    descriptor: EnvDescriptor | None = None,
) -> tuple[SkillMetrics, TrajectoryBatch]:
    """One argmax rollout per grid skill of ``level`` from reset: the metrics and the rollouts (for the latent map).

    :param descriptor: where the env's position lives (travel metrics); None: the env's own.
    """
    hierarchy.config.check_level(level)
    skills = latent_grid(grid_points, hierarchy.latent_dim)
    # No episode cap, as in training: a skill is judged over its own horizon (Pendulum's 200-step cap < 490).
    batch_env = make_batch_env(env_id, skills.shape[0], seed, time_limit=False)
    try:
        batch, _ = rollout(hierarchy, level, torch.from_numpy(skills), batch_env)
        metrics = skill_metrics(hierarchy, level, batch_env, skills, rollout_batch=batch, descriptor=descriptor)
    finally:
        batch_env.close()
    return metrics, batch


def _cell(value: Any, key: str = "") -> str:
    if value is None:
        return "-"
    if key == "success_rate":
        return f"{float(value):.0%}"
    if isinstance(value, bool | int | np.integer):
        return str(int(value))
    value = float(value)
    return f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"


def aligned_table(header: list[str], rows: list[list[str]]) -> str:
    """A Markdown table with right-aligned, padded columns (readable as is on a terminal, too)."""
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.rjust(w) for c, w in zip(cells, widths)) + " |"

    rule = "|" + "|".join("-" * (w + 1) + ":" for w in widths) + "|"
    return "\n".join([line(header), rule, *(line(r) for r in rows)])


def metrics_table(metrics: dict[str, Any]) -> str:
    """The per-level metrics as an aligned Markdown table."""
    n_levels = int(metrics["n_levels"])
    header = ["level", *(_HEADERS[k] for k in LEVEL_KEYS)]
    rows = [[str(level), *(_cell(metrics[f"level_{level}"].get(k), k) for k in LEVEL_KEYS)]
            for level in range(1, n_levels + 1)]
    return aligned_table(header, rows)


def repertoire_table(metrics: dict[str, Any]) -> str:
    """The per-level repertoire metrics (:mod:`~sb3_hlsl.evaluation.repertoire`) as an aligned Markdown table.

    '' if none were measured.
    """
    n_levels = int(metrics["n_levels"])
    entries = [metrics[f"level_{level}"].get("repertoire") for level in range(1, n_levels + 1)]
    if not any(entries):
        return ""
    header = ["level", *(h for h, _, _ in REPERTOIRE_COLUMNS)]
    rows = []
    for level, entry in enumerate(entries, 1):
        entry = entry or {}
        cells = [str(level)]
        for _, key, fmt in REPERTOIRE_COLUMNS:
            value = entry.get(key)
            cells.append("-" if value is None else fmt.format(float(value)))
        rows.append(cells)
    return aligned_table(header, rows)


def coverage_table(metrics: dict[str, Any]) -> str:
    """State coverage per level (:mod:`~sb3_hlsl.evaluation.coverage`) as an aligned Markdown table; '' if none."""
    n_levels = int(metrics["n_levels"])
    entries = [metrics[f"level_{level}"].get("coverage") for level in range(1, n_levels + 1)]
    if not any(entries):
        return ""
    header = ["level", "cells", "random-action cells", "ratio", "env steps"]
    rows = [[str(level), "-", "-", "-", "-"] if not e else
            [str(level), str(e["cells"]), str(e["random_cells"]), f"{e['ratio']:.2f}", str(e["env_steps"])]
            for level, e in enumerate(entries, 1)]
    return aligned_table(header, rows)


def expressivity_table(metrics: dict[str, Any]) -> str:
    """Skill expressivity per level and task as an aligned Markdown table; '' if it was not measured."""
    measured = metrics.get("expressivity")
    if not measured:
        return ""
    names = list(measured["tasks"])
    header = ["level", "every", *(f"{name} share" for name in names), *(f"{name} return" for name in names)]
    rows = [["primitive", "7", *("100%" for _ in names),
             *(f"{measured['tasks'][n]['primitive_return']:.0f}" for n in names)]]
    for level in measured["levels"]:
        entries = [measured["tasks"][n]["levels"][level] for n in names]
        rows.append([level, str(entries[0]["steps"]),
                     *("-" if e["share"] is None else f"{e['share']:.0%}" for e in entries),
                     *(f"{e['return']:.0f}" for e in entries)])
    return aligned_table(header, rows)


def describe_extensions(configs: list[dict[str, Any]]) -> str:
    """``composition_guard (measure=both), best_phase (survival=True)``: each extension with its non-default fields."""
    from sb3_hlsl.extensions.base import EXTENSIONS

    if not configs:
        return "no extensions (the paper's algorithm)"
    parts = []
    for config in configs:
        name = config["name"]
        cls = EXTENSIONS.get(name)  # None: a custom extension not imported here
        try:
            defaults = {} if cls is None else cls().config()
        except (ValueError, TypeError):  # one whose fields have no defaults
            defaults = {}
        changed = [f"{k}={v}" for k, v in config.items() if k != "name" and defaults.get(k, object()) != v]
        parts.append(f"{name} ({', '.join(changed)})" if changed else name)
    return ", ".join(parts)


def markdown_report(
    metrics: dict[str, Any], images: dict[int, dict[str, pathlib.Path]], out_dir: pathlib.Path, notes: list[str]
) -> str:
    """The text of ``report.md``: what was measured, the table, then each level's pictures (relative links)."""
    lines = [
        "# HLSL skill report",
        "",
        f"- model: `{metrics['model']}`",
        f"- env: `{metrics['env']}` (every skill run once from reset, argmax actions, the level's full horizon)",
        f"- levels: {metrics['n_levels']}; metrics grid: {metrics['grid_points']} points per latent dimension "
        f"({metrics['level_1']['n_skills']} skills); reset seed {metrics['seed']}",
        *([] if metrics.get("extensions") is None
          else [f"- trained with: {describe_extensions(metrics['extensions'])}"]),
        f"- written {metrics['created']}",
        "",
        "## Skill metrics per level",
        "",
        "success = share of skills that kept the pole up for the whole horizon; len = steps before falling; "
        "travel = cart displacement x_end - x_0 across skills (a wide range means the skills really differ: "
        "the networks never see x).",
        "",
        metrics_table(metrics),
        "",
        f"Selection score (how `sb3-hlsl train --seeds` ranks seeds): **{metrics['selection_score']:.3f}** "
        f"= {SCORE_FORMULA}; a term whose numbers are missing is left out.",
        "",
    ]
    repertoire = repertoire_table(metrics)
    if repertoire:
        lines += [
            "## Skill repertoire per level",
            "",
            "A 4 x 4 percentile grid of skills, each run from 40 random reset states (and again from warm states, "
            "where a uniformly random skill of the level left the cart), plus a 9 x 9 grid of the SkillWrapper's "
            "action box for steadiness (docs/benchmarks.md, 'Skill repertoire'). N_eff: distinguishable skills of "
            "16 (held-out classifier on behaviour features; chance: the same with labels permuted). Var(mu), "
            "sigma: the encoder's posterior-mean variance and mean sigma per latent dimension (sigma 1 = the "
            "dimension carries nothing). consistency: a skill's travel spread across start states over the "
            "spread between skills (lower is better). chained: the mean episode length (of 1000 steps) when "
            "uniformly random skills of the level are chained, as SkillWrapper's random policy does. "
            "hold still / cruise: the best skill's share of steps with |x_dot| < 0.3 and |theta| < 0.2, or "
            "within 0.25 m/s of -1 / +1 m/s.",
            "",
            repertoire,
            "",
        ]
    coverage = coverage_table(metrics)
    if coverage:
        lines += [
            "## State coverage per level (METRA)",
            "",
            "Distinct 1 x 1 m cells of the body's position (x, or x-y) visited by 48 trajectories of skills with codes "
            "uniform on the SkillWrapper's latent square, each run for the level's horizon from reset (stopping where "
            "the episode ends), beside the same count for uniformly random actions over the same env steps.",
            "",
            coverage,
            "",
        ]
    expressivity = expressivity_table(metrics)
    if expressivity:
        lines += [
            "## Skill expressivity per level",
            "",
            "A planner that tries the 81 skills of a 9 x 9 grid of the SkillWrapper's action box on copies of the "
            "state at every decision (every 7 steps at level 1, 49 above) and runs the best by task reward plus an "
            "LQR cost-to-go; share = its return over the same planner's over every 7-step primitive action "
            "sequence (docs/downstream.md), mean of 3 episodes. hold: go to 3 m and stay; goto+10 / goto-10: "
            "the same at +-10 m. A share near 100% means an agent over that level can do the task as well as "
            "over primitive actions.",
            "",
            expressivity,
            "",
        ]
    if notes:
        lines += ["> " + note for note in notes] + [""]
    for level in sorted(images):
        lines += [f"## Level {level}", ""]
        files = images[level]
        if "atlas" in files:
            lines += [
                "Skill atlas: x(t) and theta(t) of each skill on a grid of z (green: survived the horizon; "
                "red: fell, the stronger the earlier).",
                "",
                f"![level {level} skill atlas]({os.path.relpath(files['atlas'], out_dir)})",
                "",
            ]
        if "latent_map" in files:
            lines += [
                "Latent map: posterior ellipses of the grid skills' trajectories, coloured by trajectory length "
                "(small, spread-out ellipses = distinguishable skills).",
                "",
                f"![level {level} latent map]({os.path.relpath(files['latent_map'], out_dir)})",
                "",
            ]
        if "skill_map" in files:
            lines += [
                "Skill map: the cart's travel and the trajectory length of every grid skill, at its z (a latent "
                "dimension the skills do not use shows as stripes along it).",
                "",
                f"![level {level} skill map]({os.path.relpath(files['skill_map'], out_dir)})",
                "",
            ]
    return "\n".join(lines)


def _plannable(env_id: str, hierarchy: SkillHierarchy) -> bool:
    """Whether the expressivity tasks (CartPole-mod's) fit the env the skills were trained on."""
    import gymnasium as gym

    from sb3_hlsl.envs.cartpole_mod import CartPoleModEnv

    probe = gym.make(env_id)
    try:
        return isinstance(probe.unwrapped, CartPoleModEnv) and hierarchy.obs_dim == 4 and hierarchy.n_actions == 2
    finally:
        probe.close()


def write_report(
    hierarchy: SkillHierarchy,
    out_dir: str | os.PathLike,
    env_id: str,
    model_path: str | os.PathLike | None = None,
    grid_points: int = DEFAULT_GRID_POINTS,
    atlas_points: int = DEFAULT_ATLAS_POINTS,
    seed: int = 0,
    images: bool = True,
    repertoire: bool = True,
    expressivity: bool = True,
    coverage: bool = True,
    extensions: list[dict[str, Any]] | None = None,
) -> Report:
    """Measure every level of ``hierarchy`` on ``env_id`` and write metrics.json, report.md and the pictures.

    Files in ``out_dir``: ``metrics.json``, ``report.md``, ``atlas_level{L}.png``, ``latent_map_level{L}.png``
    and, for a 2-d latent, ``skill_map_level{L}.png``.

    :param model_path: recorded in the report (where the measured model lives).
    :param grid_points: metrics (and latent map) grid points per latent dimension (20: the training grid).
    :param atlas_points: atlas grid points per latent dimension (7: 49 readable panels).
    :param images: False writes only the numbers (no Matplotlib needed).
    :param repertoire: also measure each level's skill repertoire (:mod:`~sb3_hlsl.evaluation.repertoire`,
        seconds per level) into ``level_L.repertoire``.
    :param expressivity: also measure skill expressivity (:func:`~sb3_hlsl.planning.skill_expressivity`,
        seconds; CartPole-mod only) into ``expressivity`` and ``level_L.expressivity``.
    :param coverage: also count METRA's state coverage (:func:`~sb3_hlsl.evaluation.coverage.state_coverage`)
        into ``level_L.coverage``, for envs whose descriptor declares a position.
    :param extensions: the config dicts of the extensions the model trained with (``model.extensions_config``),
        recorded in ``extensions`` and the report's header; None: not known (a bare hierarchy).
    """
    if grid_points < 1 or atlas_points < 1:
        raise ValueError(f"grid sizes must be >= 1, got grid_points={grid_points}, atlas_points={atlas_points}")
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    descriptor = env_descriptor(env_id)
    metrics: dict[str, Any] = {
        "model": None if model_path is None else str(model_path),
        "env": env_id,
        "n_levels": hierarchy.n_levels,
        "grid_points": grid_points,
        "atlas_points": atlas_points,
        "seed": seed,
        "created": _dt.datetime.now().isoformat(timespec="seconds"),
        "extensions": None if extensions is None else [dict(c) for c in extensions],
    }
    pictures: dict[int, dict[str, pathlib.Path]] = {}
    notes: list[str] = []
    draw = images
    for level in range(1, hierarchy.n_levels + 1):
        result, batch = evaluate_level(hierarchy, level, env_id, grid_points, seed, descriptor)
        values = result.to_dict()
        metrics[f"level_{level}"] = {key: values.get(key) for key in LEVEL_KEYS}
        if repertoire:
            probe = ProbeConfig(seed=seed, descriptor=descriptor)
            measured = repertoire_metrics(hierarchy, level, env_id, probe).to_dict()
            # strict JSON: an infinite consistency (no skill's mean travel differs) is written as null
            finite = {k: (v if math.isfinite(v) else None) for k, v in measured.items()}
            metrics[f"level_{level}"]["repertoire"] = finite
        if coverage and descriptor.behaviour_dims:
            counted = state_coverage(hierarchy, level, env_id, descriptor, seed=seed)
            metrics[f"level_{level}"]["coverage"] = None if counted is None else counted.to_dict()
        if not draw:
            continue
        try:
            files: dict[str, pathlib.Path] = {}
            atlas = atlas_rollouts(hierarchy, level, env_id, atlas_points, seed, descriptor)
            files["atlas"] = save_png(skill_atlas_image(atlas), out / f"atlas_level{level}.png")
            latent = level_latent_map(
                hierarchy, level, batch,
                title=f"level {level}: posteriors of {len(batch)} grid skills (from reset)",
            )
            files["latent_map"] = save_png(latent, out / f"latent_map_level{level}.png")
            if hierarchy.latent_dim == 2:
                skill_map = level_skill_map(hierarchy, level, batch, descriptor)
                files["skill_map"] = save_png(skill_map, out / f"skill_map_level{level}.png")
            pictures[level] = files
        except DependencyNotInstalled as err:
            notes.append(f"pictures skipped: {err}")
            draw = False
    if expressivity:
        if _plannable(env_id, hierarchy):
            from sb3_hlsl.planning import skill_expressivity

            measured_expressivity = skill_expressivity(hierarchy, n_episodes=3, seed=seed)
            metrics["expressivity"] = measured_expressivity
            for level, shares in measured_expressivity["levels"].items():
                metrics[f"level_{level}"]["expressivity"] = shares
        else:
            notes.append(f"skill expressivity skipped: its planner tasks are CartPole-mod's, and {env_id} is not")
    metrics["selection_score"] = selection_score(metrics)
    metrics_path = out / "metrics.json"
    metrics_path.write_text(json.dumps(metrics, indent=2) + "\n")
    markdown_path = out / "report.md"
    markdown_path.write_text(markdown_report(metrics, pictures, out, notes))
    return Report(metrics, metrics_path, markdown_path, pictures, notes)
