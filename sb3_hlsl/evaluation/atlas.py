"""The skill atlas: one small plot per skill on a grid of z, so a level's skill space can be read at a glance.

The latent map (:func:`~sb3_hlsl.evaluation.latent_map.latent_map_image`) says whether skills are
*distinguishable*; it does not say what they *do*. The atlas does: for each z of a small percentile
grid (7 x 7 by default) it runs the level's skill once from reset (argmax, the level's full horizon)
and draws the cart position x(t) and the pole angle theta(t) in one panel. Panels are laid out like
the latent map (z[0] to the right, z[1] upwards), so neighbouring panels are neighbouring skills and
a smooth skill space shows as smoothly changing curves.

Both curves are normalised so they share one axis without twin-axis clutter:

* theta by the env's angle limit, so +-1 is "the pole fell";
* x, drawn as the travel x(t) - x(0) (reset positions differ by up to 0.1 m), by ONE scale for the
  whole level (the largest |travel| over all panels, printed in the title), so panels stay
  comparable: a skill that barely moves is a flat blue line next to one that drives off.

The background colour says how long the skill survived: green if it reached the level's horizon,
red-ish otherwise, the stronger the earlier it fell. A healthy level-2/3 atlas is mostly green with
blue lines fanning out (different travel); a collapsed one is uniformly red or identical panels.

Drawing (:func:`skill_atlas_figure`) is a pure function of arrays (:class:`AtlasData`) so it is
testable without a model; :func:`atlas_rollouts` produces those arrays from a hierarchy.
Matplotlib's object-oriented API is used (never pyplot, as in ``latent_map``) and imported lazily.
"""

from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.error import DependencyNotInstalled

from sb3_hlsl.envs.base import BatchEnv
from sb3_hlsl.envs.batch import make_batch_env
from sb3_hlsl.envs.descriptor import EnvDescriptor
from sb3_hlsl.evaluation.latent_map import latent_map_image
from sb3_hlsl.evaluation.skill_map import skill_map_image
from sb3_hlsl.model.hierarchy import SkillHierarchy
from sb3_hlsl.sampling.data import TrajectoryBatch
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.sampling.selection import latent_grid
from sb3_hlsl.training.diagnostics import grid_posteriors

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

__all__ = [
    "DEFAULT_ATLAS_POINTS",
    "PANEL_LABEL",
    "AtlasData",
    "atlas_grid",
    "atlas_rollouts",
    "level_latent_map",
    "level_skill_map",
    "save_png",
    "skill_atlas_figure",
    "skill_atlas_image",
    "survival_colour",
]

#: points per latent dimension of the atlas grid (7 x 7 = 49 panels for a 2-d latent)
DEFAULT_ATLAS_POINTS = 7
#: matplotlib label of every skill panel's axes (tests count them)
PANEL_LABEL = "skill-panel"

#: panel colours: survived the whole horizon / fell at once / fell just before the horizon
_GREEN = np.array((0.78, 0.92, 0.76))
_RED = np.array((0.95, 0.52, 0.50))
_PALE = np.array((1.00, 0.90, 0.78))
_X_COLOUR = "#1f4e9c"
_THETA_COLOUR = "#d2691e"


@dataclass(frozen=True)
class AtlasData:
    """What the atlas draws: one from-reset rollout per grid skill.

    :param level: the level the skills belong to.
    :param skills: (N, D) skill codes, in :func:`atlas_grid` order.
    :param layout: (rows, cols) of the panel grid; ``rows * cols == N``.
    :param x: (N, T) cart position per step (valid up to ``lengths``), or None for an env without
        a position (no travel curve is drawn).
    :param theta: (N, T) pole angle per step (radians), or None for an env without one.
    :param lengths: (N,) steps each rollout lasted before it terminated (``horizon`` = survived).
    :param horizon: the level's horizon (``hierarchy.horizon(level)``).
    :param angle_limit: the env's angle limit in radians (normalises theta); None: by the largest |theta|.
    """

    level: int
    skills: np.ndarray
    layout: tuple[int, int]
    x: np.ndarray | None
    theta: np.ndarray | None
    lengths: np.ndarray
    horizon: int
    angle_limit: float | None = None

    def __post_init__(self) -> None:
        n = self.skills.shape[0]
        rows, cols = self.layout
        if rows * cols != n:
            raise ValueError(f"layout {self.layout} has {rows * cols} panels for {n} skills")
        curves = [c for c in (self.x, self.theta) if c is not None]
        if any(c.shape != curves[0].shape or c.shape[0] != n for c in curves) or self.lengths.shape != (n,):
            shapes = {"x": None if self.x is None else self.x.shape, "theta": None if self.theta is None else
                      self.theta.shape, "lengths": self.lengths.shape}
            raise ValueError(f"{shapes} do not fit {n} skills")
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")


def atlas_grid(points_per_dim: int = DEFAULT_ATLAS_POINTS, latent_dim: int = 2) -> tuple[np.ndarray, tuple[int, int]]:
    """The atlas's skill codes and panel layout.

    A 1-d latent gets one row of ``points_per_dim`` panels; a 2-d latent the full percentile grid
    (:func:`latent_grid`, row-major, first coordinate slowest); with more dimensions only the first
    two vary (the rest are 0, the prior mean), because a 7^D grid of panels would be unreadable.

    :returns: ((N, latent_dim) float32 codes, (rows, cols)).
    """
    if points_per_dim < 1:
        raise ValueError(f"points_per_dim must be >= 1, got {points_per_dim}")
    if latent_dim == 1:
        return latent_grid(points_per_dim, 1), (1, points_per_dim)
    plane = latent_grid(points_per_dim, 2)
    skills = np.zeros((plane.shape[0], latent_dim), dtype=np.float32)
    skills[:, :2] = plane
    return skills, (points_per_dim, points_per_dim)


def _panel_position(index: int, layout: tuple[int, int], latent_dim: int) -> tuple[int, int]:
    """(row, col) of grid skill ``index``: z[0] to the right, z[1] upwards, as on the latent map."""
    rows = layout[0]
    if latent_dim == 1:
        return 0, index
    a, b = divmod(index, rows)  # skill = (v[a], v[b]) in latent_grid's row-major order
    return rows - 1 - b, a


def survival_colour(length: float, horizon: int) -> tuple[float, float, float]:
    """Panel background: green if the skill lasted its horizon, else red fading to pale the later it fell."""
    if length >= horizon:
        return tuple(float(c) for c in _GREEN)  # type: ignore[return-value]
    frac = float(np.clip(length / horizon, 0.0, 1.0))
    return tuple(float(c) for c in (1 - frac) * _RED + frac * _PALE)  # type: ignore[return-value]


def _survival_cmap(mcolors: Any) -> Any:
    """The colours of :func:`survival_colour` for falls, on [0, 1] (fraction of the horizon), for the legend."""
    return mcolors.LinearSegmentedColormap.from_list(
        "hlsl_survival", [tuple(_RED), tuple(_PALE)]
    )


def _matplotlib() -> tuple[Any, Any, Any, Any]:
    try:
        from matplotlib import colors as mcolors
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.cm import ScalarMappable
        from matplotlib.figure import Figure
    except ImportError as err:
        raise DependencyNotInstalled(
            'the skill atlas needs matplotlib; install it with `pip install "sb3-hlsl[extra]"`'
        ) from err
    return Figure, FigureCanvasAgg, mcolors, ScalarMappable


def _format_z(z: np.ndarray) -> str:
    return "z=(" + ",".join(f"{v:+.2f}" for v in z[:2]) + ")"


def skill_atlas_figure(data: AtlasData, title: str = "", panel_inches: float = 1.35) -> Figure:
    """Draw the atlas of ``data`` on a new Matplotlib ``Figure`` (with an Agg canvas attached).

    Every skill panel's axes carry the label :data:`PANEL_LABEL`, so callers can count or find them.

    :param title: first line of the figure title (default: "level L skills from reset").
    :param panel_inches: size of one panel; the figure grows with the layout.
    """
    Figure, FigureCanvasAgg, mcolors, ScalarMappable = _matplotlib()
    rows, cols = data.layout
    n = data.skills.shape[0]
    shaped = data.x if data.x is not None else data.theta
    t_max = int(data.horizon) if shaped is None else shaped.shape[1]
    latent_dim = data.skills.shape[1]
    lengths = np.asarray(data.lengths, dtype=np.int64)
    valid = np.arange(t_max)[None, :] < lengths[:, None]  # (N, T)

    # Displacement from the start: reset positions differ by up to 0.1 m, which would hide short skills' travel.
    x = None if data.x is None else np.asarray(data.x, dtype=np.float64)
    x_scale = 1.0
    if x is not None:
        x = x - x[:, :1]
        x_abs = np.abs(np.where(valid, x, 0.0))
        x_scale = max(float(x_abs.max()) if x_abs.size else 0.0, 1e-3)
    theta = None if data.theta is None else np.asarray(data.theta, dtype=np.float64)
    theta_scale = 1.0
    if theta is not None and data.angle_limit is not None:
        theta_scale = float(data.angle_limit)
    elif theta is not None:
        theta_scale = max(float(np.abs(np.where(valid, theta, 0.0)).max()) if theta.size else 0.0, 1e-6)

    width = cols * panel_inches + 1.0
    height = rows * panel_inches * 0.85 + 1.7
    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, sharex=True, sharey=True, squeeze=False)
    fig.subplots_adjust(left=0.6 / width, right=1 - 0.25 / width, top=1 - 0.95 / height, bottom=1.05 / height,
                        wspace=0.08, hspace=0.32)
    steps = np.arange(t_max)
    horizon = int(data.horizon)
    for i in range(n):
        r, c = _panel_position(i, data.layout, latent_dim)
        ax = axes[r][c]
        ax.set_label(PANEL_LABEL)
        length = int(lengths[i])
        ax.set_facecolor(survival_colour(length, horizon))
        if length > 0 and x is not None:
            ax.plot(steps[:length], x[i, :length] / x_scale, color=_X_COLOUR, linewidth=1.0)
        if length > 0 and theta is not None:
            ax.plot(steps[:length], theta[i, :length] / theta_scale, color=_THETA_COLOUR, linewidth=1.0)
        note = "" if length >= horizon else f"fell@{length}"
        if x is not None:
            travel = float(x[i, length - 1] - x[i, 0]) if length > 0 else 0.0
            note = f"dx {travel:+.3g} m  {note}".rstrip()
        ax.text(0.03, 0.04, note, transform=ax.transAxes, fontsize=5.5, color="0.15")
        ax.set_title(_format_z(data.skills[i]), fontsize=6.5, pad=2)
        ax.axhline(0.0, color="0.6", linewidth=0.4, zorder=0)
        ax.tick_params(labelsize=5, length=2, pad=1)
    ax0 = axes[0][0]
    ax0.set_xlim(0, max(horizon - 1, 1))
    ax0.set_ylim(-1.15, 1.15)
    ax0.set_yticks([-1, 0, 1])

    head = title or f"level {data.level}: {n} skills from reset (argmax, horizon {horizon} steps)"
    legend = []
    if x is not None:
        legend.append(f"blue: travel x(t) - x(0) (±1 = ±{x_scale:.3g} m)")
    if theta is not None:
        legend.append(f"orange: pole angle (±1 = ±{math.degrees(theta_scale):.0f}°)")
    fig.suptitle(f"{head}\n" + ("   ".join(legend) or "the env declares no position or angle to draw"), fontsize=9)
    fig.text(0.5, 0.62 / height, "z[0] →   (panel x axis: step, 0 .. horizon " f"{horizon})",
             ha="center", fontsize=7)
    if latent_dim >= 2:
        fig.text(0.12 / width, 0.5, "z[1] →", rotation=90, va="center", fontsize=7)
    # Legend of the background colours: a bar for "fell after this fraction of the horizon", a green patch.
    cax = fig.add_axes((0.22, 0.2 / height, 0.42, 0.1 / height))
    norm = mcolors.Normalize(vmin=0.0, vmax=1.0)
    bar = fig.colorbar(ScalarMappable(norm=norm, cmap=_survival_cmap(mcolors)), cax=cax, orientation="horizontal")
    bar.set_ticks([0.0, 0.5, 1.0])
    bar.set_ticklabels(["fell at step 0", "fell at half the horizon", "fell just before it"])
    bar.ax.tick_params(labelsize=6)
    gax = fig.add_axes((0.68, 0.2 / height, 0.03, 0.1 / height))
    gax.set_facecolor(tuple(_GREEN))
    gax.set_xticks([])
    gax.set_yticks([])
    gax.text(1.25, 0.5, "survived the whole horizon", transform=gax.transAxes, va="center", fontsize=6)
    return fig


def _figure_to_array(fig: Any) -> np.ndarray:
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def skill_atlas_image(data: AtlasData, title: str = "") -> np.ndarray:
    """The atlas as an (H, W, 3) uint8 RGB array (see :func:`skill_atlas_figure`)."""
    return _figure_to_array(skill_atlas_figure(data, title))


def _batch_env(env: BatchEnv | gym.Env | str, n: int, seed: int) -> tuple[BatchEnv, bool]:
    if isinstance(env, BatchEnv) and not isinstance(env, gym.Env | str):
        return env, False
    return make_batch_env(env, n, seed, time_limit=False), True  # a skill's own horizon, as in training


def atlas_rollouts(
    hierarchy: SkillHierarchy,
    level: int,
    env: BatchEnv | gym.Env | str,
    points_per_dim: int = DEFAULT_ATLAS_POINTS,
    seed: int = 0,
    descriptor: EnvDescriptor | None = None,
) -> AtlasData:
    """Run one argmax rollout from reset per atlas skill and collect what the atlas draws.

    :param env: an env id / Gymnasium env (a batch of copies is built, seeded with ``seed``) or a
        ``BatchEnv`` with one copy per atlas skill.
    :param descriptor: where position and angle live; None: the env's own ``hlsl_descriptor``
        (an env that declares none gets no curves, only survival colours).
    """
    hierarchy.config.check_level(level)
    skills, layout = atlas_grid(points_per_dim, hierarchy.latent_dim)
    batch_env, owned = _batch_env(env, skills.shape[0], seed)
    try:
        if batch_env.num_envs != skills.shape[0]:
            raise ValueError(f"the batch env has {batch_env.num_envs} copies but the atlas {skills.shape[0]} skills")
        batch, _ = rollout(hierarchy, level, torch.from_numpy(skills), batch_env)
        facts = batch_env.hlsl_descriptor if descriptor is None else descriptor
    finally:
        if owned:
            batch_env.close()
    obs = batch.observations.numpy()
    return AtlasData(
        level=level,
        skills=skills,
        layout=layout,
        x=None if facts.position_dim is None else obs[..., facts.position_dim].astype(np.float64),
        theta=None if facts.angle_dim is None else obs[..., facts.angle_dim].astype(np.float64),
        lengths=batch.lengths.numpy().astype(np.int64),
        horizon=hierarchy.horizon(level),
        angle_limit=facts.angle_limit,
    )


def level_latent_map(
    hierarchy: SkillHierarchy, level: int, batch: TrajectoryBatch, title: str = "", size: int = 520
) -> np.ndarray:
    """The latent map (posterior ellipses) of a level's grid rollouts ``batch`` (one row per grid skill, from reset)."""
    mu, logvar = grid_posteriors(hierarchy, level, batch)
    return latent_map_image(
        mu.numpy(), logvar.numpy(), batch.lengths.numpy(), hierarchy.horizon(level),
        title=title or f"level {level}: posteriors of {len(batch)} grid skills", size=size,
    )


def level_skill_map(
    hierarchy: SkillHierarchy, level: int, batch: TrajectoryBatch, descriptor: EnvDescriptor, title: str = ""
) -> np.ndarray:
    """The skill map (travel and length over the grid of z) of a level's grid rollouts ``batch`` (from reset)."""
    if batch.skills is None:
        raise ValueError("the skill map needs the grid codes of the rollouts (batch.skills)")
    lengths = batch.lengths.numpy()
    travel = None
    if descriptor.position_dim is not None:
        x = batch.observations[..., descriptor.position_dim].double().numpy()  # (N, T)
        travel = x[np.arange(len(x)), lengths - 1] - x[:, 0]
    return skill_map_image(
        batch.skills.numpy(), travel, lengths, hierarchy.horizon(level),
        title=title or f"level {level}: what the {len(batch)} grid skills do (one rollout from reset each)",
    )


def save_png(image: np.ndarray, path: str | pathlib.Path) -> pathlib.Path:
    """Write an (H, W, 3) uint8 image as PNG (Pillow, which Matplotlib depends on)."""
    try:
        from PIL import Image
    except ImportError as err:  # pragma: no cover - Pillow comes with matplotlib
        raise DependencyNotInstalled(
            'writing PNGs needs Pillow; install it with `pip install "sb3-hlsl[extra]"`'
        ) from err
    target = pathlib.Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(target)
    return target
