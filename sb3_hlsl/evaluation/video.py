"""Videos of a grid of skills side by side: what the skills of a level actually do.

Each tile runs one skill of a small percentile grid of z (5 x 5 by default, laid out like the latent
map: z[0] to the right, z[1] upwards) from reset in the evaluation env (``CartPole-mod-eval``: a
wide track and a 50-degree limit, so skills can show how they drive without being cut short).
All skills run at once as one batched argmax rollout; the frames are then drawn from the recorded
states with the env's own ``rgb_array`` renderer (``set_state`` + ``render``), so the video shows
exactly the trajectories the metrics measure. A tile whose skill falls is frozen on its final state
and marked red; its label says when it fell. Tiles still up at the end get a green label.

The renderer keeps the camera on the cart, and the evaluation env draws a small cart on a 200 m
view, so each tile is the central band of the frame around the cart (track, cart, pole, tick
labels) at full resolution instead of a shrunken full frame, where the cart would be a few pixels.

Gymnasium's MuJoCo envs render the same way when their observation holds the whole ``qpos``
(the ``sb3_hlsl/<Env>-v5`` ids, which observe the torso's x): each frame is ``set_state(qpos,
qvel)`` of a recorded observation, rendered small (:data:`MUJOCO_TILE` pixels) with the env's own
camera, which follows the torso. So a MuJoCo model trained on envpool, which cannot report states,
still gets its videos: the observations are the states that matter for a picture.

Frames are streamed to ffmpeg one at a time through imageio-ffmpeg's ``write_frames`` (a 490-step
level-3 video of 25 tiles would be over a gigabyte held in memory as a clip). imageio-ffmpeg ships
its own ffmpeg binary, so no system ffmpeg is needed, and unlike moviepy it has no 1.x / 2.x API
split to pin. imageio-ffmpeg and Pillow are optional extras, imported lazily.
"""

from __future__ import annotations

import math
import os
import pathlib
from collections.abc import Callable, Generator
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.error import DependencyNotInstalled

from sb3_hlsl.envs.batch import make_batch_env
from sb3_hlsl.evaluation.atlas import _panel_position, atlas_grid, save_png
from sb3_hlsl.model.hierarchy import SkillHierarchy
from sb3_hlsl.sampling.rollout import rollout

__all__ = [
    "DEFAULT_VIDEO_POINTS", "EVAL_ENV_ID", "VideoResult", "default_steps", "skill_video", "tile_crop", "video_env_id",
]

#: skills per latent dimension in a video (5 x 5 = 25 tiles)
DEFAULT_VIDEO_POINTS = 5
#: the env videos are rendered in (docs/algorithm.md, section 0.2)
EVAL_ENV_ID = "CartPole-mod-eval"
#: height of the label strip above each tile, and the gap between tiles (pixels)
LABEL_HEIGHT = 34
GAP = 4
#: fraction of the frame kept per tile: (left, top, right, bottom); the cart is always at the centre
TILE_CROP = (0.3, 0.58, 0.7, 0.86)
_INSTALL_HINT = 'install it with `pip install "sb3-hlsl[extra]"`'
#: side of a MuJoCo tile in pixels (rendered at that size; the camera already follows the torso)
MUJOCO_TILE = 192


def video_env_id(train_env_id: str | None) -> str:
    """The env a model's videos are rendered in: ``CartPole-mod-eval`` for the CartPole-mod family
    (a wide track, so skills show how they drive), the training env itself for any other env."""
    if train_env_id is None or train_env_id.split("/")[-1].startswith("CartPole-mod"):
        return EVAL_ENV_ID
    return train_env_id


@dataclass
class _Stage:
    """A render env that can be put at a recorded observation: ``put(obs)`` then ``render()``.

    :param env: the Gymnasium env (``rgb_array``); closed by the caller.
    :param put: puts the env at one recorded observation row (float64).
    :param crop: the part of each frame a tile shows.
    """

    env: gym.Env
    put: Callable[[np.ndarray], None]
    crop: tuple[float, float, float, float]


def _stage(env_id: str) -> _Stage:
    """The render env of ``env_id``, or a clear error saying why its skills cannot be drawn."""
    try:
        probe_env = gym.make(env_id)
    except gym.error.Error as err:
        raise ValueError(f"{env_id} cannot be rendered: {err}") from err
    base: Any = probe_env.unwrapped
    is_mujoco = hasattr(base, "model") and hasattr(base, "data") and hasattr(base, "frame_skip")
    probe_env.close()
    if is_mujoco:
        if getattr(base, "_exclude_current_positions_from_observation", True):
            name = env_id.split("/")[-1]
            raise ValueError(
                f"{env_id} does not observe the torso's position, so a recorded observation does not say "
                f"where to draw it; render the id that does, sb3_hlsl/{name} (`--env sb3_hlsl/{name}`)"
            )
        if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
            # Headless: Gymnasium would try GLFW first, which needs a display, and fail on the first
            # frame; EGL renders off-screen (on a GPU, or in software through Mesa).
            os.environ["MUJOCO_GL"] = "egl"
        env = gym.make(env_id, render_mode="rgb_array", width=MUJOCO_TILE, height=MUJOCO_TILE)
        mj: Any = env.unwrapped
        nq, nv = mj.model.nq, mj.model.nv

        def put(obs: np.ndarray) -> None:  # obs = (qpos, qvel, ...): the velocity only matters for physics
            mj.set_state(obs[:nq], obs[nq : nq + nv])

        return _Stage(env=env, put=put, crop=(0.0, 0.0, 1.0, 1.0))
    env = gym.make(env_id, render_mode="rgb_array")
    inner: Any = env.unwrapped  # set_state is this project's env API, not Gymnasium's
    if not callable(getattr(inner, "set_state", None)):
        env.close()
        raise ValueError(f"{env_id} cannot be rendered from recorded states (its env has no set_state)")
    return _Stage(env=env, put=inner.set_state, crop=TILE_CROP)


@dataclass(frozen=True)
class VideoResult:
    """What :func:`skill_video` wrote.

    :param video: the mp4 file.
    :param frame: a PNG of the last frame (every tile's final state), for a quick look.
    :param n_frames: frames in the video (``steps + 1``: the start state and one per step).
    :param size: (width, height) of the frames in pixels.
    :param lengths: (N,) steps each tile's skill lasted before it fell (``steps`` = did not fall).
    """

    video: pathlib.Path
    frame: pathlib.Path
    n_frames: int
    size: tuple[int, int]
    lengths: np.ndarray


def _require_writer() -> Any:
    """The ``imageio_ffmpeg`` module, or a clear error naming the extra to install.

    Checked before the rollout and the rendering, so a missing extra fails at once, not after them.
    """
    try:
        import imageio_ffmpeg
    except ImportError as err:
        raise DependencyNotInstalled(f"writing skill videos needs imageio-ffmpeg; {_INSTALL_HINT}") from err
    return imageio_ffmpeg


def _open_writer(
    imageio_ffmpeg: Any, path: pathlib.Path, size: tuple[int, int], fps: int
) -> Generator[None, np.ndarray | None, None]:
    """A started ffmpeg writer: ``send`` it (height, width, 3) uint8 RGB frames, then ``close`` it.

    H.264 in yuv420p with ffmpeg's default quality (crf 23) and the "fast" preset, the settings the
    videos were always written with. ``macro_block_size=2``: the frames already have even sides (all
    yuv420p needs); imageio-ffmpeg's default of 16 would rescale them, so the video would no longer
    have the size :class:`VideoResult` reports.

    :param imageio_ffmpeg: the module, from :func:`_require_writer`.
    :param path: the mp4 to write.
    :param size: (width, height) of the frames, both even.
    :param fps: frames per second.
    """
    writer = imageio_ffmpeg.write_frames(
        str(path),
        size,
        fps=fps,
        codec="libx264",
        pix_fmt_in="rgb24",
        pix_fmt_out="yuv420p",
        quality=None,
        macro_block_size=2,
        ffmpeg_log_level="error",
        output_params=["-preset", "fast"],
    )
    writer.send(None)  # run the generator up to its first ``yield``: ffmpeg is started
    return writer


def _pil() -> tuple[Any, Any, Any]:
    try:
        from PIL import Image, ImageDraw, ImageFont
    except ImportError as err:
        raise DependencyNotInstalled(f"labelling video tiles needs Pillow; {_INSTALL_HINT}") from err
    return Image, ImageDraw, ImageFont


def _font(image_font: Any, size: int) -> Any:
    try:
        return image_font.load_default(size=size)  # Pillow >= 10.1: a scalable font
    except TypeError:  # pragma: no cover - older Pillow
        return image_font.load_default()


def default_steps(hierarchy: SkillHierarchy, level: int, fps: int = 50) -> int:
    """The level's horizon, but at least two seconds of video (a level-1 skill lasts only 7 steps)."""
    return max(hierarchy.horizon(level), 2 * fps)


def tile_crop(frame_shape: tuple[int, ...], crop: tuple[float, float, float, float] = TILE_CROP) -> tuple[slice, slice]:
    """Row and column slices of a frame kept for a tile (``crop`` in fractions of width and height)."""
    h, w = frame_shape[:2]
    left, top, right, bottom = crop
    rows = slice(round(top * h), round(bottom * h))
    cols = slice(round(left * w), round(right * w))
    return rows, cols


def _even(n: int) -> int:
    return n + (n % 2)


def skill_video(
    hierarchy: SkillHierarchy,
    level: int,
    path: str | os.PathLike,
    env_id: str = EVAL_ENV_ID,
    points_per_dim: int = DEFAULT_VIDEO_POINTS,
    steps: int | None = None,
    fps: int = 50,
    seed: int = 0,
    frame_path: str | os.PathLike | None = None,
) -> VideoResult:
    """Render an mp4 of a grid of ``level`` skills side by side, each from reset, plus a PNG of its last frame.

    :param path: the mp4 to write (folders are created).
    :param env_id: env the skills run in; it must render ``rgb_array`` frames and restore states with
        ``set_state`` (the CartPole-mod family does).
    :param points_per_dim: grid points per latent dimension (tiles: that squared for a 2-d latent).
    :param steps: steps to run (default :func:`default_steps`); beyond the level's horizon the skill
        simply continues (it keeps re-selecting sub-skills).
    :param frame_path: the PNG (default: ``<path stem>_frame.png`` next to the video).
    """
    hierarchy.config.check_level(level)
    if fps < 1:
        raise ValueError(f"fps must be >= 1, got {fps}")
    steps = default_steps(hierarchy, level, fps) if steps is None else int(steps)
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    limit = gym.spec(env_id).max_episode_steps
    if limit is not None and steps > limit:
        raise ValueError(f"steps must be <= {limit}, the time limit of {env_id}; got {steps}")
    imageio_ffmpeg = _require_writer()
    image_mod, draw_mod, font_mod = _pil()

    stage = _stage(env_id)  # before the rollout: an env that cannot be drawn fails at once
    render_env, base = stage.env, stage.env.unwrapped
    try:
        skills, layout = atlas_grid(points_per_dim, hierarchy.latent_dim)
        n = skills.shape[0]
        batch_env = make_batch_env(env_id, n, seed)
        position = batch_env.hlsl_descriptor.position_dim  # the observation dim the label reads x from
        try:
            codes = torch.from_numpy(skills)
            if level == 1:
                batch, _ = rollout(hierarchy, 1, codes, batch_env, n_steps=steps)
            else:
                top_steps = math.ceil(steps / hierarchy.sub_skill_period(level))
                batch, _ = rollout(hierarchy, level, codes, batch_env, n_top_steps=top_steps)
        finally:
            batch_env.close()
        obs = batch.observations.numpy()[:, :steps].astype(np.float64)  # (N, steps, S)
        lengths = np.minimum(batch.lengths.numpy(), steps)
        # (N, D): the observation where each copy stopped (the frames replay observations, not env states,
        # which for MuJoCo hold more than a picture needs and which envpool cannot report)
        final = np.asarray(batch.final_observations if batch.final_observations is not None else batch.final_states,
                           dtype=np.float64)
        # Frame t shows the state before step t; frame `steps` the state after the last one.
        # A copy that ended at length L shows its final (terminal) state from frame L on.
        states = np.concatenate([obs, obs[:, -1:]], axis=1)  # (N, steps + 1, S)
        t_idx = np.arange(steps + 1)[None, :]
        ended = t_idx >= lengths[:, None]
        states[ended] = np.broadcast_to(final[:, None, :], states.shape)[ended]
        # Ended within the video; an end exactly at the time limit is a truncation, not a fall.
        raw_lengths = batch.lengths.numpy()
        assert batch.terminated is not None
        at_limit = limit is not None and steps >= limit
        fell = batch.terminated.numpy() & ((raw_lengths < steps) | ((raw_lengths == steps) & (not at_limit)))

        render_env.reset(seed=seed)
        try:
            probe = base.render()
        except Exception as err:  # MuJoCo's FatalError / RuntimeError when no OpenGL backend works
            raise ValueError(
                f"{env_id} could not render a frame ({type(err).__name__}: {err}); for MuJoCo, set MUJOCO_GL to "
                "egl or osmesa (and install the matching library)"
            ) from err
        if not isinstance(probe, np.ndarray) or probe.ndim != 3:
            raise ValueError(f"{env_id} did not return an rgb_array frame")
        rows_sl, cols_sl = tile_crop(probe.shape, stage.crop)
        tile_h = rows_sl.stop - rows_sl.start
        tile_w = cols_sl.stop - cols_sl.start
        n_rows, n_cols = layout
        width = _even(n_cols * tile_w + (n_cols + 1) * GAP)
        height = _even(n_rows * (tile_h + LABEL_HEIGHT) + (n_rows + 1) * GAP)
        origins = []
        for i in range(n):
            r, c = _panel_position(i, layout, hierarchy.latent_dim)
            origins.append((GAP + c * (tile_w + GAP), GAP + r * (tile_h + LABEL_HEIGHT + GAP)))
        font = _font(font_mod, 13)
        small = _font(font_mod, 11)
        z_labels = ["z=(" + ", ".join(f"{v:+.2f}" for v in z[:2]) + ")" for z in skills]

        video = pathlib.Path(path)
        video.parent.mkdir(parents=True, exist_ok=True)
        frame_file = pathlib.Path(frame_path) if frame_path is not None else video.with_name(video.stem + "_frame.png")
        tiles: list[np.ndarray | None] = [None] * n
        canvas = np.full((height, width, 3), 255, dtype=np.uint8)
        writer = _open_writer(imageio_ffmpeg, video, (width, height), fps)
        try:
            for t in range(steps + 1):
                for i in range(n):
                    frozen = t > lengths[i]
                    if frozen and tiles[i] is not None:
                        continue  # fallen: keep the final frame
                    stage.put(states[i, t])
                    frame = base.render()
                    tile = np.asarray(frame)[rows_sl, cols_sl]
                    if fell[i] and t >= lengths[i]:
                        tile = (0.75 * tile + 0.25 * np.array((230, 60, 60))).astype(np.uint8)  # red tint
                    tiles[i] = tile
                    x0, y0 = origins[i]
                    canvas[y0 + LABEL_HEIGHT : y0 + LABEL_HEIGHT + tile_h, x0 : x0 + tile_w] = tile
                image = image_mod.fromarray(canvas)
                draw = draw_mod.Draw(image)
                for i in range(n):
                    x0, y0 = origins[i]
                    down = fell[i] and t >= lengths[i]
                    made_it = t == steps and not down
                    fill = (250, 215, 215) if down else (210, 240, 210) if made_it else (235, 240, 250)
                    draw.rectangle((x0, y0, x0 + tile_w - 1, y0 + LABEL_HEIGHT - 1), fill=fill)
                    draw.text((x0 + 4, y0 + 2), z_labels[i], fill=(20, 20, 20), font=font)
                    if down:
                        status = f"fell at step {int(lengths[i])}"
                    else:
                        status = f"up all {steps} steps" if made_it else f"step {t}"
                    where = "" if position is None else f"   x = {float(states[i, t, position]):+.2f} m"
                    draw.text((x0 + 4, y0 + 18), f"{status}{where}",
                              fill=(170, 20, 20) if down else (60, 60, 60), font=small)
                frame_rgb = np.ascontiguousarray(np.asarray(image))
                writer.send(frame_rgb)
        finally:
            writer.close()
        save_png(frame_rgb, frame_file)
    finally:
        render_env.close()
    return VideoResult(video=video, frame=frame_file, n_frames=steps + 1, size=(width, height), lengths=lengths)
