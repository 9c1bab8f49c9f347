"""The skill map: what each latent dimension does, as heat maps of behaviour over the grid of z.

The latent map shows the *encoder's* side of a level (can the skills be told apart?); the atlas shows
a few skills in detail. Neither shows at a glance whether the *decoder* uses both latent dimensions.
The skill map does: for every skill of the report's grid (20 x 20, one rollout from reset each) it
colours the cell at z by the cart's travel and by how long the skill survived. A dimension that
changes nothing shows as stripes along it (the decoder ignores that dimension); a level that uses
both shows structure in both directions.

Drawing is a pure function of arrays (testable without a model) and uses Matplotlib's
object-oriented API, never pyplot, as the latent map does.
"""

from __future__ import annotations

import numpy as np

from sb3_hlsl.evaluation.latent_map import _matplotlib

__all__ = ["grid_cells", "skill_map_image"]


def grid_cells(codes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(axis values of z[0] (n0,), of z[1] (n1,), cell index (N, 2)) of N codes on a Cartesian grid."""
    codes = np.asarray(codes, dtype=np.float64)
    if codes.ndim != 2 or codes.shape[1] != 2:
        raise ValueError(f"the skill map needs (N, 2) grid codes (a 2-d latent), got {codes.shape}")
    axes = [np.unique(codes[:, d]) for d in range(2)]
    if len(axes[0]) * len(axes[1]) != len(codes):
        raise ValueError(f"{len(codes)} codes are not a full {len(axes[0])} x {len(axes[1])} grid")
    cells = np.column_stack([np.searchsorted(axes[d], codes[:, d]) for d in range(2)])
    return axes[0], axes[1], cells


def skill_map_image(
    codes: np.ndarray,
    travel: np.ndarray | None,
    lengths: np.ndarray,
    horizon: int,
    title: str = "",
    size: tuple[int, int] = (900, 420),
) -> np.ndarray:
    """Heat maps over the grid of z: cart travel (if known) and trajectory length, as an RGB image.

    :param codes: (N, 2) the grid skills' codes (a full Cartesian grid, any order).
    :param travel: (N,) each skill's travel from reset (m), or None where the env has no position.
    :param lengths: (N,) each rollout's length (``horizon`` = survived).
    :param horizon: the level's horizon (top of the length colour scale).
    :param title: figure title.
    :param size: (width, height) in pixels.
    :returns: (height, width, 3) uint8 RGB image.
    """
    z0, z1, cells = grid_cells(codes)
    lengths = np.asarray(lengths, dtype=np.float64).reshape(-1)
    if lengths.shape[0] != len(cells) or (travel is not None and np.shape(travel) != lengths.shape):
        raise ValueError("codes, travel and lengths must describe the same N skills")
    Figure, FigureCanvasAgg, _, _, _, _ = _matplotlib()

    def as_image(values: np.ndarray) -> np.ndarray:
        image = np.full((len(z1), len(z0)), np.nan)  # rows: z[1] upwards; columns: z[0] to the right
        image[cells[:, 1], cells[:, 0]] = values
        return image

    panels: list[tuple[str, np.ndarray, str, tuple[float, float]]] = []
    if travel is not None:  # symmetric about 0, so left and right read alike
        travel_image = as_image(np.asarray(travel, dtype=np.float64))
        bound = float(np.nanmax(np.abs(travel_image))) or 1.0
        panels.append(("cart travel from reset (m)", travel_image, "coolwarm", (-bound, bound)))
    panels.append(("trajectory length (steps)", as_image(lengths), "viridis", (0.0, float(horizon))))
    dpi = 100
    fig = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    extent = (z0[0], z0[-1], z1[0], z1[-1])
    for k, (label, image, cmap, (low, high)) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1)
        shown = ax.imshow(image, origin="lower", extent=extent, aspect="auto", cmap=cmap,
                          vmin=low, vmax=high, interpolation="nearest")
        fig.colorbar(shown, ax=ax, fraction=0.046, pad=0.04, label=label)
        ax.set_xlabel("z[0]")
        ax.set_ylabel("z[1]")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
