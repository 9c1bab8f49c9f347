"""MuJoCo on envpool: EnvpoolBatchEnv against Gymnasium's own v5 envs, the routing, the descriptor, and
HLSL training on an env that cannot set its state (warm-ups in place).

Skipped, with the reason, when the ``mujoco`` extra (mujoco + envpool) is not installed.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("mujoco", reason="MuJoCo tests need the mujoco extra: pip install -e '.[mujoco]'")
pytest.importorskip("envpool", reason="envpool tests need the mujoco extra: pip install -e '.[mujoco]'")

from conftest import tiny_model

from sb3_hlsl.envs import GymBatchEnv, env_descriptor, make_batch_env
from sb3_hlsl.envs.envpool_batch import EnvpoolBatchEnv, envpool_kwargs
from sb3_hlsl.extensions import WarmStart
from sb3_hlsl.sampling.rollout import has_state_access


def _with_x(env_id: str, **kwargs) -> gym.Env:
    """The env with its planar position observed, as ``sb3_hlsl/<env_id>`` makes it."""
    return gym.make(f"sb3_hlsl/{env_id}", **kwargs)


@pytest.mark.parametrize(
    ("env_id", "steps", "scale", "tol"),
    [("Hopper-v5", 40, 1.0, 1e-5), ("Walker2d-v5", 40, 1.0, 1e-5), ("HalfCheetah-v5", 100, 0.3, 1e-6),
     ("Swimmer-v5", 100, 1.0, 1e-6), ("Ant-v5", 3, 1.0, 1e-5)],
)
def test_envpool_steps_like_gymnasiums_own_env(env_id: str, steps: int, scale: float, tol: float) -> None:
    """Copy 0 and a Gymnasium env started from its (float32) reset state see the same observations and end.

    The tolerance covers the float32 rounding of the start state, which chaotic contact dynamics
    amplify (Ant after a few steps, HalfCheetah under full-range actions): the engine is the same.
    """
    batch = make_batch_env(_with_x(env_id), 3, seed=1)
    assert isinstance(batch, EnvpoolBatchEnv)
    ref = _with_x(env_id)
    ref.reset(seed=0)
    base = ref.unwrapped
    nq, nv = base.model.nq, base.model.nv
    obs = batch.reset()
    assert obs.dtype == np.float32 and obs.shape == (3, *ref.observation_space.shape)
    base.set_state(obs[0, :nq].astype(np.float64), obs[0, nq:nq + nv].astype(np.float64))
    rng = np.random.default_rng(0)
    for _ in range(steps):
        actions = rng.uniform(-scale, scale, size=(3, *batch.action_space.shape)).astype(np.float32)
        obs, ended = batch.step(actions)
        ref_obs, _, terminated, truncated, _ = ref.step(actions[0])
        np.testing.assert_allclose(obs[0], ref_obs, rtol=tol, atol=tol * (1 + np.abs(ref_obs).max()))
        assert ended[0] == (terminated or truncated)
        if ended[0]:
            break


def test_masks_frozen_ends_and_resets() -> None:
    batch = make_batch_env(_with_x("Hopper-v5"), 4, seed=0)
    obs0 = batch.reset()
    mask = np.array([True, False, True, False])
    obs1, ended = batch.step(np.zeros((4, 3), dtype=np.float32), mask)
    assert not ended.any()
    np.testing.assert_array_equal(obs1[~mask], obs0[~mask])  # unstepped copies keep their observation
    assert (obs1[mask] != obs0[mask]).any()
    # a hopper kicked hard falls; its copy then stays frozen until reset
    kick = np.tile(np.array([[1.0, -1.0, 1.0]], dtype=np.float32), (4, 1))
    for _ in range(200):
        obs, ended = batch.step(kick)
        if ended.all():
            break
    assert ended.all()
    frozen, again = batch.step(kick)
    np.testing.assert_array_equal(frozen, obs)
    assert again.all()
    first = np.array([True, False, False, False])
    fresh = batch.reset(first)
    assert fresh[0, 1] > 1.2 and not batch.step(np.zeros((4, 3), np.float32), first)[1][0]
    with pytest.raises(ValueError, match="bool"):  # an int mask would index copies, not select them
        batch.step(np.zeros((4, 3), np.float32), np.ones(4, dtype=int))
    with pytest.raises(ValueError, match=r"mask must have shape \(4,\)"):
        batch.reset(np.ones(3, dtype=bool))
    with pytest.raises(NotImplementedError, match="no state access"):
        batch.get_state()
    with pytest.raises(NotImplementedError, match="no state access"):
        batch.set_state(np.zeros((4, 12)))
    assert not has_state_access(batch)


def test_a_time_limit_ends_copies_and_no_limit_does_not() -> None:
    limited = make_batch_env(_with_x("Swimmer-v5", max_episode_steps=5), 2, seed=0)
    limited.reset()
    ends = [limited.step(np.zeros((2, 2), np.float32))[1].copy() for _ in range(5)]
    assert not ends[3].any() and ends[4].all()
    unlimited = make_batch_env(_with_x("Swimmer-v5", max_episode_steps=5), 2, seed=0, time_limit=False)
    unlimited.reset()
    assert not any(unlimited.step(np.zeros((2, 2), np.float32))[1].any() for _ in range(20))


def test_routing_falls_back_to_gymnasium_when_envpool_cannot_reproduce_the_env() -> None:
    assert envpool_kwargs(_with_x("Hopper-v5")) == ("Hopper-v5", {"exclude_current_positions_from_observation": False})
    assert envpool_kwargs(gym.make("Hopper-v5")) == ("Hopper-v5", {})
    assert envpool_kwargs(gym.make("Hopper-v5", render_mode="rgb_array")) == ("Hopper-v5", {})  # as HLSL makes it
    # a keyword envpool spells differently, and a wrapper that changes the actions: Gymnasium's env
    odd = make_batch_env(_with_x("Hopper-v5", healthy_z_range=(0.5, float("inf"))), 2, seed=0)
    assert isinstance(odd, GymBatchEnv)
    rescaled = gym.wrappers.RescaleAction(_with_x("Hopper-v5"), -2.0, 2.0)
    assert isinstance(make_batch_env(rescaled, 2, seed=0), GymBatchEnv)
    # Gymnasium's MuJoCo env has state access through qpos, qvel and the solver's warm start
    assert odd.supports_state
    odd.reset()
    states = odd.get_state()
    assert states.shape == (2, 6 + 6 + 6)
    obs = odd.set_state(states[::-1].copy())
    np.testing.assert_allclose(obs[0, :6], states[1, :6], rtol=1e-6)


def test_a_copied_mujoco_state_continues_exactly_even_with_contacts() -> None:
    """Ant's contacts: with qacc_warmstart in the state, a copy steps bit for bit like the original."""
    batch = GymBatchEnv(lambda: _with_x("Ant-v5"), 2, seed=0)
    batch.reset()
    rng = np.random.default_rng(0)
    for _ in range(5):  # leave the reset pose, so the solver's warm start is not zero
        batch.step(rng.uniform(-0.3, 0.3, (2, 8)).astype(np.float32))
    state = batch.get_state()
    batch.set_state(np.stack([state[0], state[0]]))
    for _ in range(20):
        action = rng.uniform(-0.3, 0.3, (1, 8)).astype(np.float32)
        obs, ended = batch.step(np.concatenate([action, action]))
        np.testing.assert_array_equal(obs[0], obs[1])
        assert ended[0] == ended[1]


def test_the_descriptor_hides_the_planar_position_from_the_networks() -> None:
    hopper = env_descriptor(_with_x("Hopper-v5"))
    assert hopper.network_obs_indices == tuple(range(1, 12)) and hopper.position_dim == 0
    assert hopper.velocity_dim == 6 and hopper.behaviour_dims == (0,) and hopper.height_dim == 1
    ant = env_descriptor(_with_x("Ant-v5"))
    assert ant.network_obs_indices[0] == 2 and ant.behaviour_dims == (0, 1) and ant.velocity_dim == 15
    assert ant.height_dim == 2 and env_descriptor(_with_x("Swimmer-v5")).height_dim is None
    default = env_descriptor(gym.make("Hopper-v5"))  # x not observed: nothing to hide, nothing to measure
    assert default.network_obs_indices == tuple(range(11)) and default.position_dim is None


@pytest.mark.slow  # a whole quick schedule on MuJoCo
def test_hlsl_trains_on_hopper_with_warm_starts_and_no_state_access() -> None:
    model = tiny_model("sb3_hlsl/Hopper-v5", extensions=[WarmStart(0.5)])
    assert isinstance(model.trainer._env(4), EnvpoolBatchEnv)  # the id HLSL makes its env from goes to envpool
    model.learn()
    assert model.trainer.done and model.num_timesteps > 0 and not model.trainer._state_access()
    assert model.hierarchy.continuous and tuple(model.hierarchy.obs_indices) == tuple(range(1, 12))
    obs, _ = _with_x("Hopper-v5").reset(seed=0)
    action, _ = model.predict(obs, level=3, skill=[0.5, -0.5])
    assert action.shape == (3,) and np.all(np.abs(action) <= 1.0)


@pytest.mark.slow  # a whole quick schedule on MuJoCo
def test_the_trainer_serves_smaller_batches_from_the_first_copies_of_a_pool() -> None:
    """envpool's copies cost 1-2 MB each: smaller requests reuse a bigger pool instead of making one."""
    from sb3_hlsl.envs.prefix import BatchPrefix

    model = tiny_model("sb3_hlsl/Hopper-v5")
    big = model.trainer._env(16)
    small = model.trainer._env(4)
    assert isinstance(small, BatchPrefix) and small.parent is big and not small.supports_state
    model.learn()
    pools = [e for e in model.trainer._envs.values() if isinstance(e, EnvpoolBatchEnv)]
    prefixes = [e for e in model.trainer._envs.values() if isinstance(e, BatchPrefix)]
    assert prefixes and len(pools) < len(model.trainer._envs)


def _can_render_mujoco() -> bool:
    """An off-screen OpenGL context can be made here (EGL, or whatever MUJOCO_GL names)."""
    import importlib.util
    import os

    if importlib.util.find_spec("imageio_ffmpeg") is None or importlib.util.find_spec("PIL") is None:
        return False
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        env = gym.make("Hopper-v5", render_mode="rgb_array", width=16, height=16)
        env.reset(seed=0)
        ok = env.render().shape == (16, 16, 3)
        env.close()
        return ok
    except Exception:
        return False


def test_a_mujoco_skill_video_draws_a_hopper_per_tile(tmp_path) -> None:
    """Videos replay recorded observations with set_state(qpos, qvel): no env state access needed."""
    if not _can_render_mujoco():
        pytest.skip("no off-screen OpenGL here (MUJOCO_GL=egl or osmesa), or the extra's imageio-ffmpeg/Pillow")
    from PIL import Image

    from sb3_hlsl.evaluation.video import GAP, LABEL_HEIGHT, MUJOCO_TILE, skill_video, video_env_id

    assert video_env_id("sb3_hlsl/Hopper-v5") == "sb3_hlsl/Hopper-v5" and video_env_id("CartPole-mod") != "CartPole-mod"
    model = tiny_model("sb3_hlsl/Hopper-v5")
    result = skill_video(model.hierarchy, 1, tmp_path / "hopper.mp4", env_id="sb3_hlsl/Hopper-v5",
                         points_per_dim=2, steps=6, fps=25)
    assert result.n_frames == 7 and result.video.stat().st_size > 1000
    with Image.open(result.frame) as png:
        frame = np.asarray(png.convert("RGB")).astype(int)
    assert result.size == (2 * MUJOCO_TILE + 3 * GAP, 2 * (MUJOCO_TILE + LABEL_HEIGHT) + 3 * GAP)
    for r in range(2):
        for c in range(2):
            x0, y0 = GAP + c * (MUJOCO_TILE + GAP), GAP + r * (MUJOCO_TILE + LABEL_HEIGHT + GAP) + LABEL_HEIGHT
            tile = frame[y0 : y0 + MUJOCO_TILE, x0 : x0 + MUJOCO_TILE]
            # the hopper is orange (red well above blue), in the middle: the camera follows its torso;
            # the checkered floor and the sky have no such pixels
            orange = (tile[..., 0] - tile[..., 2] > 80) & (tile[..., 1] > 60)
            third = MUJOCO_TILE // 3
            middle, sides = orange[:, third:-third].sum(), orange.sum() - orange[:, third:-third].sum()
            assert middle > 100 and sides < 0.2 * middle, f"no hopper in the middle of tile ({r}, {c})"
    with pytest.raises(ValueError, match="sb3_hlsl/Hopper-v5"):  # Hopper-v5 does not observe x
        skill_video(model.hierarchy, 1, tmp_path / "no.mp4", env_id="Hopper-v5", points_per_dim=2, steps=6)


def test_the_render_command_draws_a_mujoco_model_in_its_own_env(tmp_path, capsys) -> None:
    if not _can_render_mujoco():
        pytest.skip("no off-screen OpenGL here (MUJOCO_GL=egl or osmesa), or the extra's imageio-ffmpeg/Pillow")
    from sb3_hlsl.cli import main

    tiny_model("sb3_hlsl/Hopper-v5").save(tmp_path / "model.zip")
    video = tmp_path / "skills.mp4"
    code = main(["render", str(tmp_path / "model.zip"), "--level", "1", "--grid", "2", "--steps", "4",
                 "--out", str(video)])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "in sb3_hlsl/Hopper-v5" in out.out and video.stat().st_size > 1000  # not CartPole-mod-eval
