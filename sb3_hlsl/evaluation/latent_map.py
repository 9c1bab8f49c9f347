"""The latent map (docs/algorithm.md, section 6): each grid skill's posterior as an ellipse in latent space.

For every grid skill the trainer encodes its argmax trajectory and draws the posterior
N(mu, diag(sigma^2)) as an ellipse (centre ``mu``, half-axes ``sigma``) in ``[-4, 4]^2``, coloured by
the trajectory's length. A healthy level shows small, spread-out ellipses (distinguishable skills)
in the long-trajectory colours; a collapsed one shows big overlapping ellipses near the origin.

The image is returned as an array (not saved) so the caller can log it to tensorboard or write a PNG.
Rendering uses Matplotlib's object-oriented API (``Figure`` + ``FigureCanvasAgg``) and never pyplot:
no global figure registry, so nothing leaks across calls and it is safe from worker threads, and the
user's interactive backend is left alone. Matplotlib is an optional extra, imported lazily.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.error import DependencyNotInstalled

__all__ = ["latent_map_image"]

#: the plotted region, as in the reference's diagnostics
LIMIT = 4.0
#: clamp on log-variances before exponentiating: keeps one diverged posterior from breaking the plot
LOGVAR_CLAMP = 20.0


def _matplotlib() -> tuple[Any, Any, Any, Any, Any, Any]:
    """Import the Matplotlib pieces used here, or explain how to install them."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.cm import ScalarMappable
        from matplotlib.collections import PatchCollection
        from matplotlib.colors import Normalize
        from matplotlib.figure import Figure
        from matplotlib.patches import Ellipse
    except ImportError as err:
        raise DependencyNotInstalled(
            'latent_map_image needs matplotlib; install it with `pip install "sb3-hlsl[extra]"`'
        ) from err
    return Figure, FigureCanvasAgg, PatchCollection, Normalize, Ellipse, ScalarMappable


def latent_map_image(
    mu: np.ndarray,
    logvar: np.ndarray,
    lengths: np.ndarray,
    horizon: int,
    title: str = "",
    size: int = 480,
) -> np.ndarray:
    """Render the posteriors of N grid skills' trajectories as an RGB image.

    :param mu: (N, D) posterior means (D >= 1; only the first two dimensions are drawn; a 1-d latent is
        drawn on the x axis at y = 0 with a thin fixed height).
    :param logvar: (N, D) posterior log-variances; half-axes are ``sigma = exp(logvar / 2)``.
    :param lengths: (N,) trajectory lengths, mapped to colour on ``[0, horizon]``.
    :param horizon: the level's horizon (top of the colour bar).
    :param title: figure title (e.g. level and iteration).
    :param size: width and height of the image in pixels.
    :returns: (size, size, 3) uint8 RGB image.
    """
    mu = np.asarray(mu, dtype=np.float64)
    logvar = np.asarray(logvar, dtype=np.float64)
    lengths = np.asarray(lengths, dtype=np.float64).reshape(-1)
    if mu.ndim != 2 or mu.shape[1] < 1 or logvar.shape != mu.shape:
        raise ValueError(f"mu and logvar must both have shape (N, D >= 1), got {mu.shape} and {logvar.shape}")
    if lengths.shape[0] != mu.shape[0]:
        raise ValueError(f"{lengths.shape[0]} lengths for {mu.shape[0]} posteriors")
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    if size < 64:
        raise ValueError(f"size must be >= 64 pixels, got {size}")
    Figure, FigureCanvasAgg, PatchCollection, Normalize, Ellipse, ScalarMappable = _matplotlib()

    sigma = np.exp(0.5 * np.clip(logvar, -LOGVAR_CLAMP, LOGVAR_CLAMP))  # (N, D)
    if mu.shape[1] >= 2:
        centres, half_axes = mu[:, :2], sigma[:, :2]
    else:
        centres = np.column_stack((mu[:, 0], np.zeros(len(mu))))
        half_axes = np.column_stack((sigma[:, 0], np.full(len(mu), 0.05)))
    # Non-finite posteriors (a diverged encoder) are parked outside the view instead of crashing Agg.
    bad = ~(np.isfinite(centres).all(axis=1) & np.isfinite(half_axes).all(axis=1))
    centres = np.where(bad[:, None], 10 * LIMIT, centres)
    half_axes = np.where(bad[:, None], 0.0, half_axes)

    dpi = 100
    fig = Figure(figsize=(size / dpi, size / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    norm = Normalize(vmin=0.0, vmax=float(horizon))
    ellipses = [
        Ellipse((float(c[0]), float(c[1])), width=2 * float(h[0]), height=2 * float(h[1]))
        for c, h in zip(centres, half_axes)
    ]
    # Longest trajectories drawn last (on top): those are the skills the selection favours.
    order = np.argsort(lengths, kind="stable")
    patches = PatchCollection([ellipses[i] for i in order], cmap="viridis", norm=norm, alpha=0.35, linewidths=0.6)
    patches.set_array(lengths[order])
    patches.set_edgecolor("face")
    ax.add_collection(patches)
    ax.scatter(centres[order, 0], centres[order, 1], c=lengths[order], cmap="viridis", norm=norm, s=4, zorder=3)
    # The prior's 1-sigma circle, for scale.
    ax.add_patch(Ellipse((0.0, 0.0), 2.0, 2.0, fill=False, linestyle="--", edgecolor="0.5", linewidth=0.8))
    ax.set_xlim(-LIMIT, LIMIT)
    ax.set_ylim(-LIMIT, LIMIT)
    ax.set_aspect("equal")
    ax.grid(True, linewidth=0.3, alpha=0.5)
    ax.set_xlabel("z[0]")
    ax.set_ylabel("z[1]" if mu.shape[1] >= 2 else "(1-d latent)")
    if title:
        ax.set_title(title, fontsize=10)
    # Colour bar from an opaque mappable: the ellipses' transparency would wash it out.
    fig.colorbar(ScalarMappable(norm=norm, cmap="viridis"), ax=ax, fraction=0.046, pad=0.04, label="trajectory length")
    fig.tight_layout()
    canvas.draw()
    image = np.asarray(canvas.buffer_rgba())[..., :3].copy()  # (H, W, 3) uint8
    return image
