"""The skill atlas, the per-level latent map and the skill video (evaluation pictures)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch
from conftest import tiny_hierarchy

from sb3_hlsl.envs import BatchCartPoleMod
from sb3_hlsl.evaluation.atlas import (
    PANEL_LABEL,
    AtlasData,
    atlas_grid,
    atlas_rollouts,
    level_latent_map,
    level_skill_map,
    save_png,
    skill_atlas_figure,
    skill_atlas_image,
    survival_colour,
)
from sb3_hlsl.evaluation.skill_map import grid_cells, skill_map_image
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.sampling.selection import latent_grid

pytestmark = pytest.mark.skipif(importlib.util.find_spec("matplotlib") is None, reason="needs matplotlib")



def synthetic_atlas(points: int = 7, horizon: int = 50) -> AtlasData:
    """Half the skills survive, the others fall at different times; x and theta are smooth curves."""
    skills, layout = atlas_grid(points, 2)
    n = skills.shape[0]
    t = np.arange(horizon)
    lengths = np.where(np.arange(n) % 2 == 0, horizon, 1 + (np.arange(n) * 7) % (horizon - 1))
    x = skills[:, :1] * t[None, :] / horizon
    theta = 0.5 * np.sin(t[None, :] / 5.0 + skills[:, 1:2])
    return AtlasData(level=2, skills=skills, layout=layout, x=x, theta=theta, lengths=lengths, horizon=horizon,
                     angle_limit=np.pi / 4)


def _near(image: np.ndarray, colour: tuple[float, float, float], tol: int = 6) -> int:
    target = np.round(np.asarray(colour) * 255).astype(int)
    return int((np.abs(image.astype(int) - target).max(axis=-1) <= tol).sum())


def test_atlas_grid_layouts():
    skills, layout = atlas_grid(7, 2)
    assert skills.shape == (49, 2) and layout == (7, 7)
    np.testing.assert_allclose(skills, latent_grid(7, 2))
    skills, layout = atlas_grid(5, 1)
    assert skills.shape == (5, 1) and layout == (1, 5)
    skills, layout = atlas_grid(3, 4)  # only the first two dimensions vary
    assert skills.shape == (9, 4) and layout == (3, 3)
    assert np.all(skills[:, 2:] == 0)
    with pytest.raises(ValueError, match="points_per_dim"):
        atlas_grid(0, 2)


@pytest.mark.slow  # a 49-panel figure
def test_atlas_has_one_panel_per_skill_laid_out_like_the_latent_map():
    data = synthetic_atlas(7)
    fig = skill_atlas_figure(data)
    panels = [ax for ax in fig.axes if ax.get_label() == PANEL_LABEL]
    assert len(panels) == 49
    # Top-left panel: smallest z[0], largest z[1]; bottom-right: largest z[0], smallest z[1].
    by_position = sorted(panels, key=lambda ax: (-ax.get_position().y0, ax.get_position().x0))
    assert by_position[0].get_title() == "z=(-2.33,+2.33)"
    assert by_position[-1].get_title() == "z=(+2.33,-2.33)"
    # Every panel draws x(t) and theta(t), ending where its skill fell.
    for ax in panels:
        assert len(ax.get_lines()) >= 2
    lengths = sorted(len(ax.get_lines()[0].get_xdata()) for ax in panels)
    assert lengths == sorted(data.lengths.tolist())


@pytest.mark.slow  # two 49-panel figures drawn
def test_atlas_image_is_not_blank_and_colours_panels_by_survival():
    data = synthetic_atlas(7)
    image = skill_atlas_image(data)
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    assert image.shape[0] > 500 and image.shape[1] > 500
    assert image.std() > 20 and len(np.unique(image.reshape(-1, 3), axis=0)) > 50
    # Survivors are green, early falls red: both colours cover real areas of the picture.
    assert _near(image, survival_colour(data.horizon, data.horizon)) > 49 * 500
    assert _near(image, survival_colour(1, data.horizon), tol=12) > 1000
    # No survivor at all: no green panel.
    dead = AtlasData(level=2, skills=data.skills, layout=data.layout, x=data.x, theta=data.theta,
                     lengths=np.full(49, 10), horizon=data.horizon, angle_limit=data.angle_limit)
    assert _near(skill_atlas_image(dead), survival_colour(data.horizon, data.horizon)) < 2000


def test_survival_colour_runs_from_red_to_pale_then_green():
    red, late, green = survival_colour(0, 100), survival_colour(99, 100), survival_colour(100, 100)
    assert red[0] > red[1] + 0.3  # clearly red
    assert late[1] > red[1]  # paler the later it fell
    assert green[1] > green[0]  # green


def test_atlas_data_checks_shapes():
    data = synthetic_atlas(3)
    with pytest.raises(ValueError, match="layout"):
        AtlasData(level=1, skills=data.skills, layout=(2, 2), x=data.x, theta=data.theta, lengths=data.lengths,
                  horizon=data.horizon)
    with pytest.raises(ValueError, match="lengths"):
        AtlasData(level=1, skills=data.skills, layout=data.layout, x=data.x, theta=data.theta,
                  lengths=data.lengths[:3], horizon=data.horizon)


@pytest.mark.parametrize("level", [1, 3])
def test_atlas_rollouts_of_a_model(level: int, tmp_path):
    model = tiny_hierarchy()
    data = atlas_rollouts(model, level, "CartPole-mod", points_per_dim=3, seed=0)
    assert data.skills.shape == (9, 2) and data.layout == (3, 3)
    assert data.horizon == model.horizon(level)
    assert data.x.shape == (9, model.horizon(level))
    assert np.all((data.lengths >= 1) & (data.lengths <= data.horizon))
    assert data.angle_limit == pytest.approx(np.pi / 4)
    # The recorded x is the rollout's cart position, from reset.
    batch, _ = rollout(model, level, torch.from_numpy(data.skills), BatchCartPoleMod(9, seed=0))
    np.testing.assert_allclose(data.x, batch.observations[..., 0].numpy())
    path = save_png(skill_atlas_image(data), tmp_path / "atlas.png")
    from PIL import Image

    with Image.open(path) as png:
        assert png.size[0] > 300 and png.size[1] > 300


def test_level_latent_map_draws_the_grid_posteriors():
    model = tiny_hierarchy()
    batch, _ = rollout(model, 2, torch.from_numpy(latent_grid(4, 2)), BatchCartPoleMod(16, seed=0))
    image = level_latent_map(model, 2, batch, size=200)
    assert image.shape == (200, 200, 3) and image.std() > 10


def test_skill_map_puts_each_skill_in_its_grid_cell():
    codes = latent_grid(4, 2)[::-1].copy()  # any order
    z0, z1, cells = grid_cells(codes)
    assert len(z0) == len(z1) == 4
    np.testing.assert_array_equal(z0[cells[:, 0]], codes[:, 0])
    np.testing.assert_array_equal(z1[cells[:, 1]], codes[:, 1])
    with pytest.raises(ValueError, match="not a full 4 x 4 grid"):
        grid_cells(codes[:-1])
    with pytest.raises(ValueError, match="2-d latent"):
        grid_cells(codes[:, :1])


def test_skill_map_shows_a_dimension_the_skills_ignore_as_stripes():
    """Travel set by z[0] alone: the travel panel's colours change along x and not along y."""
    codes = latent_grid(10, 2)
    image = skill_map_image(codes, travel=10.0 * codes[:, 0], lengths=np.full(100, 70), horizon=70,
                            size=(600, 300))
    assert image.shape == (300, 600, 3)
    panel = image[60:240, 60:200].astype(int)  # inside the left (travel) heat map
    assert np.abs(np.diff(panel, axis=0)).mean() < 1.0  # stripes: nothing changes upwards (z[1])
    assert np.abs(panel[:, -1] - panel[:, 0]).mean() > 50  # ... and a lot changes to the right (z[0])
    no_position = skill_map_image(codes, None, np.full(100, 70), 70)
    assert no_position.std() > 10  # the length panel alone


def test_level_skill_map_of_a_model():
    model = tiny_hierarchy()
    batch, _ = rollout(model, 2, torch.from_numpy(latent_grid(4, 2)), BatchCartPoleMod(16, seed=0))
    from sb3_hlsl.envs import env_descriptor

    image = level_skill_map(model, 2, batch, env_descriptor(BatchCartPoleMod(1)))
    assert image.ndim == 3 and image.std() > 10


@pytest.mark.skipif(
    importlib.util.find_spec("imageio_ffmpeg") is None or importlib.util.find_spec("pygame") is None,
    reason="needs imageio-ffmpeg and pygame",
)
def test_skill_video_tiles_show_a_cart_each(tmp_path, monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    from PIL import Image

    from sb3_hlsl.envs import CartPoleModEnv
    from sb3_hlsl.evaluation.video import GAP, LABEL_HEIGHT, skill_video

    model = tiny_hierarchy()
    result = skill_video(model, 2, tmp_path / "skills.mp4", points_per_dim=2, steps=15, fps=25)
    assert result.video.stat().st_size > 1000
    assert result.n_frames == 16 and result.lengths.shape == (4,)
    with Image.open(result.frame) as png:
        frame = np.asarray(png.convert("RGB"))
    assert (frame.shape[1], frame.shape[0]) == result.size
    # The mp4 decodes to every frame at the reported size and fps, and its last frame is the PNG
    # (up to H.264's loss): the video is written frame by frame, unscaled.
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(result.video))
    meta = reader.__next__()
    assert tuple(meta["size"]) == result.size and meta["fps"] == 25
    decoded = [np.frombuffer(b, np.uint8).reshape(frame.shape) for b in reader]
    assert len(decoded) == result.n_frames
    assert np.abs(decoded[-1].astype(np.int16) - frame).mean() < 8
    # Four tiles in a 2 x 2 grid; each tile (below its label strip) shows the cart.
    width, height = result.size
    tile_w = (width - 3 * GAP) // 2
    tile_h = (height - 3 * GAP) // 2 - LABEL_HEIGHT
    assert CartPoleModEnv.CART_COLOR == (0, 0, 0)
    for r in range(2):
        for c in range(2):
            x0 = GAP + c * (tile_w + GAP)
            y0 = GAP + r * (tile_h + LABEL_HEIGHT + GAP) + LABEL_HEIGHT
            tile = frame[y0 : y0 + tile_h, x0 : x0 + tile_w]
            dark = (tile.max(axis=-1) < 70).sum()  # the black cart (red-tinted once fallen); the track is grey
            assert dark > 30, f"no cart in tile ({r}, {c})"


def test_an_env_without_position_or_angle_gets_no_curves_and_no_travel() -> None:
    """Gymnasium's CartPole declares no descriptor: nothing is drawn or measured as 'cart position'."""
    from sb3_hlsl.envs import EnvDescriptor, make_batch_env
    from sb3_hlsl.training.diagnostics import skill_metrics

    model = tiny_hierarchy()
    generic = atlas_rollouts(model, 2, "CartPole-v1", points_per_dim=2, seed=0)
    assert generic.x is None and generic.theta is None and generic.angle_limit is None
    declared = atlas_rollouts(model, 2, BatchCartPoleMod(4, seed=0), points_per_dim=2)
    assert declared.x is not None and declared.theta is not None
    assert declared.angle_limit == pytest.approx(np.pi / 4)
    grid = latent_grid(2, 2)
    metrics = skill_metrics(model, 2, make_batch_env("CartPole-v1", 4, seed=0), grid)
    assert metrics.travel_range is None and "travel_range" not in metrics.to_dict()
    # the same env with a descriptor passed in measures travel along the declared dimension
    told = skill_metrics(model, 2, make_batch_env("CartPole-v1", 4, seed=0), grid,
                         descriptor=EnvDescriptor((1, 2, 3), position_dim=0))
    assert told.travel_range is not None and told.travel_range >= 0
    if importlib.util.find_spec("matplotlib") is not None:
        image = skill_atlas_image(generic)
        assert image.ndim == 3 and image.shape[2] == 3
