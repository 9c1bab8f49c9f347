"""Tests for CartPole-mod (single and batched), GymBatchEnv, make_batch_env and registration."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # rendering tests run headless
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.classic_control.cartpole import CartPoleEnv
from gymnasium.error import DependencyNotInstalled

import sb3_hlsl.envs as hlsl_envs
from sb3_hlsl.envs import (
    BatchCartPoleMod,
    BatchEnv,
    CartPoleModEnv,
    EnvDescriptor,
    GymBatchEnv,
    cartpole_step,
    cartpole_terminated,
    env_descriptor,
    make_batch_env,
)
from sb3_hlsl.envs.testing import ToyEnv6x3

REPO_ROOT = Path(__file__).resolve().parents[1]
TRAIN_ID = "sb3_hlsl:CartPole-mod"
EVAL_ID = "sb3_hlsl:CartPole-mod-eval"


def _random_states(rng: np.random.Generator, n: int, scale: float = 0.3) -> np.ndarray:
    return rng.uniform(-scale, scale, size=(n, 4))


# ---------------------------------------------------------------------------------------- dynamics
def test_dynamics_bit_identical_to_gymnasium_cartpole_euler() -> None:
    rng = np.random.default_rng(0)
    ref = CartPoleEnv()
    ref.reset(seed=0)
    assert ref.kinematics_integrator == "euler"
    states = _random_states(rng, 200, scale=1.0)
    for _ in range(5):
        actions = rng.integers(0, 2, size=len(states))
        new = cartpole_step(states, actions)
        for j in range(len(states)):
            ref.state = states[j].copy()
            ref.steps_beyond_terminated = None
            ref.step(int(actions[j]))
            np.testing.assert_array_equal(new[j], ref.state)
        states = new


def test_single_env_trajectory_bit_identical_to_gymnasium_cartpole() -> None:
    """CartPoleModEnv (scalar path) vs Gymnasium's CartPoleEnv from the same state, 300 steps."""
    rng = np.random.default_rng(10)
    ref, env = CartPoleEnv(), CartPoleModEnv()
    ref.reset(seed=0)
    start = np.array([0.01, -0.02, 0.03, 0.04])
    ref.state = start.copy()
    env.set_state(start)
    n_steps = 0
    for a in rng.integers(0, 2, size=300).tolist():
        ref.steps_beyond_terminated = None  # CartPoleEnv would end at 12 degrees; keep it quiet
        obs_ref = ref.step(a)[0]
        obs, _, terminated, _, _ = env.step(a)
        np.testing.assert_array_equal(env.get_state(), ref.state)
        np.testing.assert_array_equal(obs, obs_ref)
        n_steps += 1
        if terminated:
            break
    assert n_steps >= 20


def test_cartpole_step_out_may_alias_input() -> None:
    rng = np.random.default_rng(1)
    s = _random_states(rng, 50)
    a = rng.integers(0, 2, size=50)
    expected = cartpole_step(s, a)
    cartpole_step(s, a, out=s)
    np.testing.assert_array_equal(s, expected)


def test_single_env_reset_matches_batch_of_one_with_same_seed() -> None:
    env = CartPoleModEnv()
    batch = BatchCartPoleMod(1, seed=123)
    obs, _ = env.reset(seed=123)
    np.testing.assert_array_equal(batch.reset()[0], obs)
    np.testing.assert_array_equal(batch.get_state()[0], env.get_state())
    assert np.all(np.abs(env.get_state()) <= 0.05)


def test_batch_matches_single_envs_step_for_step_with_masks_and_resets() -> None:
    """B singles vs one batch from identical states, random actions and masks, across terminations."""
    n, steps = 12, 400
    rng = np.random.default_rng(2)
    batch = BatchCartPoleMod(n, seed=5)
    singles = [CartPoleModEnv() for _ in range(n)]
    start = _random_states(rng, n, scale=0.05)
    obs_b = batch.set_state(start)
    for env, s, ob in zip(singles, start, obs_b):
        np.testing.assert_array_equal(env.set_state(s), ob)

    n_terminations = 0
    for _ in range(steps):
        actions = rng.integers(0, 2, size=n)
        mask = rng.random(n) < 0.8
        before = batch.get_state()
        obs_b, term_b = batch.step(actions, mask)
        assert not term_b[~mask].any()
        for i, env in enumerate(singles):
            if mask[i]:
                obs, reward, term, trunc, _ = env.step(int(actions[i]))
                assert reward == 1.0 and not trunc
                np.testing.assert_array_equal(obs_b[i], obs)
                assert term_b[i] == term
            else:
                np.testing.assert_array_equal(batch.get_state()[i], before[i])
        np.testing.assert_array_equal(batch.get_state(), np.stack([e.get_state() for e in singles]))

        if term_b.any():
            n_terminations += int(term_b.sum())
            ended = term_b.copy()
            # An ended copy is frozen: stepping it again reports terminated without moving it.
            frozen = batch.get_state()
            obs_again, term_again = batch.step(actions, ended)
            assert term_again[ended].all() and not term_again[~ended].any()
            np.testing.assert_array_equal(batch.get_state(), frozen)
            np.testing.assert_array_equal(obs_again, frozen.astype(np.float32))
            # Reset the ended copies in the batch and carry the new states over to the singles.
            obs_b = batch.reset(ended)
            np.testing.assert_array_equal(batch.get_state()[~ended], frozen[~ended])
            new_states = batch.get_state()
            assert np.all(np.abs(new_states[ended]) <= 0.05)
            for i in np.flatnonzero(ended):
                np.testing.assert_array_equal(singles[i].set_state(new_states[i]), obs_b[i])
    assert n_terminations >= 5  # random pushes make the pole fall within ~50-100 steps


def test_batch_hot_path_equals_masked_path() -> None:
    rng = np.random.default_rng(3)
    start = _random_states(rng, 64, scale=0.05)
    a, b = BatchCartPoleMod(64), BatchCartPoleMod(64)
    a.set_state(start)
    b.set_state(start)
    for _ in range(20):
        actions = rng.integers(0, 2, size=64)
        oa, ta = a.step(actions)
        ob, tb = b.step(actions, np.ones(64, dtype=bool))
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ta, tb)


# ---------------------------------------------------------------------------------------- termination
def test_termination_thresholds() -> None:
    lim = math.pi / 4
    states = np.array(
        [
            [0.0, 0.0, lim, 0.0],  # exactly on the angle limit: alive (strict inequality)
            [0.0, 0.0, -np.nextafter(lim, 1.0), 0.0],
            [1000.0, 0.0, 0.0, 0.0],
            [-1000.1, 0.0, 0.0, 0.0],
            [500.0, 3.0, 0.7, -1.0],
        ]
    )
    np.testing.assert_array_equal(cartpole_terminated(states, lim, 1000.0), [False, True, False, True, False])

    env = CartPoleModEnv()
    env.set_state(np.array([0.0, 0.0, lim - 1e-3, 1.0]))  # theta grows by 0.02 -> past 45 degrees
    _, reward, terminated, truncated, _ = env.step(1)
    assert terminated and reward == 1.0 and not truncated
    env.set_state(np.array([999.99, 10.0, 0.0, 0.0]))  # x -> 1000.19
    assert env.step(0)[2]
    env.set_state(np.array([0.0, 0.0, 0.6, 0.0]))  # 34 degrees: fine for CartPole-mod
    assert not env.step(0)[2]

    batch = BatchCartPoleMod(3)
    batch.set_state(np.array([[0.0, 0.0, lim - 1e-3, 1.0], [999.99, 10.0, 0.0, 0.0], [0.0, 0.0, 0.6, 0.0]]))
    np.testing.assert_array_equal(batch.step(np.array([1, 0, 0]))[1], [True, True, False])


def test_eval_env_settings() -> None:
    env = gym.make(EVAL_ID)
    base = env.unwrapped
    assert isinstance(base, CartPoleModEnv)
    assert base.theta_threshold_radians == pytest.approx(math.radians(50))
    assert base.x_threshold == 100.0
    assert env.spec is not None and env.spec.max_episode_steps == 2400
    assert base.world_width == 200.0
    assert gym.make(TRAIN_ID).spec.max_episode_steps == 1000
    base.set_state(np.array([0.0, 0.0, 0.8, 0.0]))  # 46 degrees: alive in eval, would end training env
    assert not base.step(0)[2]
    base.set_state(np.array([100.0, 1.0, 0.0, 0.0]))
    assert base.step(0)[2]


def test_batch_max_episode_steps_truncation_counts_as_end() -> None:
    batch = BatchCartPoleMod(4, max_episode_steps=5, seed=0)
    batch.reset()
    acts = np.array([0, 1, 0, 1])
    mask = np.array([True, True, True, False])
    for _ in range(4):
        assert not batch.step(acts, mask)[1].any()
    np.testing.assert_array_equal(batch.step(acts, mask)[1], [True, True, True, False])
    # set_state starts a new episode: the step counter restarts.
    batch.set_state(batch.get_state())
    for _ in range(4):
        assert not batch.step(acts)[1].any()
    assert batch.step(acts)[1].all()


# ---------------------------------------------------------------------------------------- checkers
_KNOWN_CHECK_WARNINGS = ("is different from the unwrapped version", "infinity")


@pytest.mark.parametrize("env_id", [TRAIN_ID, EVAL_ID])
def test_gymnasium_and_sb3_check_env(env_id: str) -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make(env_id), skip_render_check=True)
        sb3_check_env(gym.make(env_id))
    unexpected = [str(w.message) for w in caught if not any(k in str(w.message) for k in _KNOWN_CHECK_WARNINGS)]
    assert unexpected == []


@pytest.mark.slow
def test_fresh_process_make_and_reimport_without_warnings() -> None:
    code = (
        "import warnings, importlib\n"
        "warnings.simplefilter('always')\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        "    warnings.simplefilter('always')\n"
        "    import gymnasium as gym\n"
        "    env = gym.make('sb3_hlsl:CartPole-mod')\n"
        "    env.reset(seed=0); env.step(1)\n"
        "    gym.make('sb3_hlsl:CartPole-mod-eval')\n"
        "    import sb3_hlsl, sb3_hlsl.envs\n"
        "    importlib.reload(sb3_hlsl.envs)\n"
        "    importlib.reload(sb3_hlsl)\n"
        "    gym.make('CartPole-mod')\n"
        "bad = [str(w.message) for w in caught if 'registry' in str(w.message) or 'Overrid' in str(w.message)]\n"
        "assert not bad, bad\n"
        "print('OK', type(env.unwrapped).__name__)\n"
    )
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")])
    res = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stderr
    assert "OK CartPoleModEnv" in res.stdout


def test_registration_is_guarded_in_process() -> None:
    import importlib

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        importlib.reload(hlsl_envs)
    assert [str(w.message) for w in caught if "registry" in str(w.message)] == []
    assert "CartPole-mod" in gym.registry and "CartPole-mod-eval" in gym.registry


# ---------------------------------------------------------------------------------------- rendering
def _cart_pixels(frame: np.ndarray) -> np.ndarray:
    """(row, col) of every pixel in the cart colour."""
    return np.argwhere(np.all(frame == np.array(CartPoleModEnv.CART_COLOR, dtype=np.uint8), axis=-1))


def test_rgb_array_render_follows_the_cart() -> None:
    pytest.importorskip("pygame")
    env = CartPoleModEnv(render_mode="rgb_array")
    env.reset(seed=0)
    frames = {}
    for x in (0.0, 300.0, 300.4):
        env.set_state(np.array([x, 0.0, 0.1, 0.0]))
        frame = env.render()
        assert frame.shape == (400, 600, 3) and frame.dtype == np.uint8
        cart = _cart_pixels(frame)
        assert len(cart) >= 1000, f"cart not visible at x={x}"  # the cart is 50x30 pixels
        assert abs(cart[:, 1].mean() - 300) < 5  # camera centred on the cart
        frames[x] = frame
    # The track (ticks, labels) scrolls, so motion is visible even though the cart stays centred.
    assert not np.array_equal(frames[300.0], frames[300.4])
    assert not np.array_equal(frames[0.0], frames[300.0])
    env.close()

    fixed = CartPoleModEnv(render_mode="rgb_array", follow_cart=False)
    fixed.set_state(np.array([300.0, 0.0, 0.1, 0.0]))  # Gymnasium-style fixed camera: cart off-screen
    assert len(_cart_pixels(fixed.render())) == 0
    fixed.set_state(np.array([1.0, 0.0, 0.1, 0.0]))
    cart = _cart_pixels(fixed.render())
    assert len(cart) >= 1000 and abs(cart[:, 1].mean() - 425) < 5  # 125 pixels per metre
    fixed.close()

    wide = gym.make(EVAL_ID, render_mode="rgb_array")
    wide.reset(seed=0)
    wide.unwrapped.set_state(np.array([90.0, 0.0, 0.2, 0.0]))
    frame = wide.render()
    assert len(_cart_pixels(frame)) >= 50  # 24/100-scale cart
    wide.close()


def test_human_render_headless() -> None:
    pytest.importorskip("pygame")
    env = CartPoleModEnv(render_mode="human")
    env.reset(seed=0)
    env.step(1)
    assert env.render() is None
    env.close()


def test_render_without_pygame_gives_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pygame", None)
    monkeypatch.setitem(sys.modules, "pygame.gfxdraw", None)
    env = CartPoleModEnv(render_mode="human")
    with pytest.raises(DependencyNotInstalled, match=r"sb3-hlsl\[extra\]"):
        env.reset(seed=0)
    env = CartPoleModEnv(render_mode="rgb_array")
    env.reset(seed=0)
    with pytest.raises(DependencyNotInstalled, match="pygame"):
        env.render()


def test_bad_render_mode() -> None:
    with pytest.raises(ValueError, match="render_mode"):
        CartPoleModEnv(render_mode="ansi")


# ---------------------------------------------------------------------------------------- bad input
def test_single_env_invalid_actions_and_states() -> None:
    env = CartPoleModEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    for bad in (2, -1, 1.0, "1", np.array([1])):
        with pytest.raises(ValueError, match="invalid action"):
            env.step(bad)
    env.step(np.int64(1))
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.set_state(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        env.set_state(np.array([0.0, np.nan, 0.0, 0.0]))


def test_batch_bad_inputs() -> None:
    batch = BatchCartPoleMod(4, seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        batch.step(np.zeros(4, dtype=int))
    batch.reset()
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        batch.step(np.zeros(3, dtype=int))
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        batch.step(np.zeros((4, 1), dtype=int))
    with pytest.raises(ValueError, match="integers"):
        batch.step(np.zeros(4))
    with pytest.raises(ValueError, match=r"\{0, 1\}"):
        batch.step(np.array([0, 1, 2, 0]))
    with pytest.raises(ValueError, match=r"\{0, 1\}"):
        batch.step(np.array([0, -1, 1, 0]))
    with pytest.raises(ValueError, match=r"mask must have shape \(4,\)"):
        batch.step(np.zeros(4, dtype=int), np.ones(5, dtype=bool))
    with pytest.raises(ValueError, match="bool"):
        batch.step(np.zeros(4, dtype=int), np.ones(4, dtype=int))
    with pytest.raises(ValueError, match=r"shape \(4, 4\)"):
        batch.set_state(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="finite"):
        batch.set_state(np.full((4, 4), np.inf))
    with pytest.raises(ValueError, match="num_envs"):
        BatchCartPoleMod(0)
    with pytest.raises(ValueError, match="x_threshold"):
        BatchCartPoleMod(2, x_threshold=-1.0)
    # Failed calls changed nothing.
    batch.step(np.ones(4, dtype=np.int8))


def test_batch_set_state_mask_and_roundtrip() -> None:
    rng = np.random.default_rng(4)
    batch = BatchCartPoleMod(6, seed=1)
    batch.reset()
    old = batch.get_state()
    new = _random_states(rng, 6)
    mask = np.array([True, False, True, False, False, True])
    obs = batch.set_state(new, mask)
    expected = np.where(mask[:, None], new, old)
    np.testing.assert_array_equal(batch.get_state(), expected)
    np.testing.assert_array_equal(obs, expected.astype(np.float32))
    np.testing.assert_array_equal(batch.observe(), obs)


def test_batch_reseed_reproduces_resets() -> None:
    batch = BatchCartPoleMod(8)
    batch.seed(42)
    first = batch.reset()
    batch.seed(42)
    np.testing.assert_array_equal(batch.reset(), first)
    mask = np.zeros(8, dtype=bool)
    mask[3] = True
    out = batch.reset(mask)
    np.testing.assert_array_equal(np.delete(out, 3, axis=0), np.delete(first, 3, axis=0))
    assert not np.array_equal(out[3], first[3])


def test_gym_batch_env_takes_box_actions_and_rejects_non_box_observations() -> None:
    assert isinstance(GymBatchEnv("Pendulum-v1", 2).action_space, gym.spaces.Box)  # a bounded box is supported
    with pytest.raises(TypeError, match="Box observation space"):
        GymBatchEnv("FrozenLake-v1", 2)


def test_gym_batch_env_state_not_supported() -> None:
    batch = GymBatchEnv("Acrobot-v1", 2, seed=0)
    obs = batch.reset()
    assert obs.shape == (2, 6)
    batch.step(np.array([0, 2]))  # stepping works
    with pytest.raises(NotImplementedError, match=r"cannot save/restore.*get_state"):
        batch.get_state()
    with pytest.raises(NotImplementedError, match="set_state"):
        batch.set_state(np.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"0\.\.2"):
        batch.step(np.array([0, 3]))


# ---------------------------------------------------------------------------------------- GymBatchEnv
def _compare_gym_batch_with_direct(env_id: str, n: int = 5, steps: int = 150) -> None:
    rng = np.random.default_rng(6)
    batch = GymBatchEnv(env_id, n, seed=0)
    direct = [gym.make(env_id) for _ in range(n)]
    batch.reset()
    for env, state in zip(direct, batch.get_state()):
        env.reset(seed=0)
        env.unwrapped.state = state.copy()
    ended = np.zeros(n, dtype=bool)
    for _ in range(steps):
        actions = rng.integers(0, 2, size=n)
        mask = rng.random(n) < 0.7
        before = batch.observe()
        obs_b, term_b = batch.step(actions, mask)
        for i, env in enumerate(direct):
            if mask[i] and not ended[i]:
                obs, _, term, trunc, _ = env.step(int(actions[i]))
                np.testing.assert_array_equal(obs_b[i], obs)
                assert term_b[i] == (term or trunc)
                ended[i] = term or trunc
            else:
                np.testing.assert_array_equal(obs_b[i], before[i])  # frozen or not selected
                assert term_b[i] == (mask[i] and ended[i])
    assert ended.any()


def test_gym_batch_env_matches_direct_stepping_cartpole_v1() -> None:
    _compare_gym_batch_with_direct("CartPole-v1")


def test_gym_batch_env_matches_direct_stepping_cartpole_mod() -> None:
    _compare_gym_batch_with_direct(TRAIN_ID)


def test_gym_batch_env_over_cartpole_mod_equals_fast_batch() -> None:
    """The generic adaptor and the NumPy batch give the same trajectories, incl. the time limit."""
    rng = np.random.default_rng(7)
    n = 6
    slow = GymBatchEnv(TRAIN_ID, n, seed=0, max_episode_steps=60)
    fast = make_batch_env(gym.make(TRAIN_ID, max_episode_steps=60), n, seed=0)
    assert isinstance(fast, BatchCartPoleMod) and fast.max_episode_steps == 60
    start = _random_states(rng, n, scale=0.02)
    np.testing.assert_array_equal(slow.set_state(start), fast.set_state(start))
    saw_end = False
    for _ in range(80):
        actions = rng.integers(0, 2, size=n)
        mask = rng.random(n) < 0.9
        obs_s, term_s = slow.step(actions, mask)
        obs_f, term_f = fast.step(actions, mask)
        np.testing.assert_array_equal(obs_s, obs_f)
        np.testing.assert_array_equal(term_s, term_f)
        saw_end |= bool(term_s.any())
    np.testing.assert_array_equal(slow.get_state(), fast.get_state())
    assert saw_end


def test_gym_batch_env_truncation_and_set_state_restart_episode() -> None:
    batch = GymBatchEnv("CartPole-v1", 2, seed=1, max_episode_steps=5)
    batch.reset()
    acts = np.array([0, 1])
    for _ in range(4):
        assert not batch.step(acts)[1].any()
    state = batch.get_state()
    assert batch.step(acts)[1].all()  # truncated by TimeLimit, counted as an end
    obs = batch.set_state(state)  # a new episode from a saved state (TimeLimit counter restarts)
    np.testing.assert_array_equal(obs, state.astype(np.float32))
    for _ in range(4):
        assert not batch.step(acts)[1].any()
    assert batch.step(acts)[1].all()


def test_toy_env_6x3_through_gym_batch_env_and_make_batch_env() -> None:
    rng = np.random.default_rng(8)
    for batch in (GymBatchEnv(ToyEnv6x3, 4, seed=3), make_batch_env(ToyEnv6x3, 4, seed=3)):
        assert isinstance(batch, GymBatchEnv) and isinstance(batch, BatchEnv)
        assert batch.observation_space.shape == (6,) and batch.action_space.n == 3
        assert batch.hlsl_descriptor == EnvDescriptor((0, 1, 2, 3, 4, 5))
        obs = batch.reset()
        assert obs.shape == (4, 6) and obs.dtype == np.float32
        start = batch.get_state()
        direct = [ToyEnv6x3() for _ in range(4)]
        for env, s in zip(direct, start):
            env.set_state(s)
        ended = np.zeros(4, dtype=bool)
        for _ in range(60):
            actions = rng.integers(0, 3, size=4)
            obs_b, term_b = batch.step(actions)
            for i, env in enumerate(direct):
                if not ended[i]:
                    obs, _, term, _, _ = env.step(int(actions[i]))
                    np.testing.assert_array_equal(obs_b[i], obs)
                    ended[i] = term
            np.testing.assert_array_equal(term_b, ended)
        np.testing.assert_array_equal(batch.get_state(), np.stack([e.get_state() for e in direct]))
        with pytest.raises(ValueError, match=r"0\.\.2"):
            batch.step(np.array([0, 1, 2, 3]))
        batch.close()


def test_make_batch_env_dispatch() -> None:
    from stable_baselines3.common.monitor import Monitor

    fast = make_batch_env(TRAIN_ID, 3, seed=0)
    assert isinstance(fast, BatchCartPoleMod) and isinstance(fast, BatchEnv)
    assert fast.max_episode_steps == 1000 and fast.x_threshold == 1000.0
    assert fast.theta_threshold_radians == pytest.approx(math.pi / 4)

    ev = make_batch_env(Monitor(gym.make(EVAL_ID)), 3)
    assert isinstance(ev, BatchCartPoleMod)
    assert ev.x_threshold == 100.0 and ev.theta_threshold_radians == pytest.approx(math.radians(50))
    assert ev.max_episode_steps == 2400

    assert make_batch_env(fast, 3) is fast
    with pytest.raises(ValueError, match="num_envs"):
        make_batch_env(fast, 4)

    slow = make_batch_env(gym.make("CartPole-v1"), 2, seed=0)
    assert isinstance(slow, GymBatchEnv) and isinstance(slow, BatchEnv)
    assert slow.hlsl_descriptor == EnvDescriptor.generic(4)
    with pytest.raises(ValueError, match="no spec"):
        make_batch_env(ToyEnv6x3(), 2)

    cartpole = EnvDescriptor((1, 2, 3), position_dim=0, angle_dim=2, angle_limit=math.pi / 4, velocity_dim=1)
    assert env_descriptor(gym.make(TRAIN_ID)) == cartpole  # through the TimeLimit/OrderEnforcing wrappers
    assert env_descriptor(TRAIN_ID) == env_descriptor(fast) == fast.hlsl_descriptor == cartpole
    assert env_descriptor("CartPole-mod-eval").angle_limit == pytest.approx(math.radians(50.0))
    # An env that declares nothing gets the safe default: every dimension seen, no position, no angle.
    generic = env_descriptor(gym.make("CartPole-v1"))
    assert generic == EnvDescriptor((0, 1, 2, 3)) and generic.position_dim is None and generic.angle_dim is None


def test_env_descriptor_bad_declarations_give_clear_errors() -> None:
    with pytest.raises(ValueError, match="distinct non-negative"):
        EnvDescriptor((0, 0, 1))
    with pytest.raises(ValueError, match="position_dim must be None or a non-negative"):
        EnvDescriptor((0, 1), position_dim=-1)
    with pytest.raises(ValueError, match="angle_limit must be None or > 0"):
        EnvDescriptor((0, 1), angle_dim=1, angle_limit=0.0)

    class Declares(ToyEnv6x3):
        hlsl_descriptor = EnvDescriptor((0, 1), position_dim=6)  # one past the last of 6 dimensions

    with pytest.raises(ValueError, match=r"position_dim refers to observation dimension 6.*only 6"):
        env_descriptor(Declares())

    class WrongType(ToyEnv6x3):
        hlsl_descriptor = (0, 1, 2)  # type: ignore[assignment]

    with pytest.raises(TypeError, match=r"must be an sb3_hlsl\.envs\.EnvDescriptor"):
        env_descriptor(WrongType())


def test_a_prefix_is_the_first_copies_of_its_parent_and_leaves_the_rest_alone():
    from sb3_hlsl.envs.prefix import BatchPrefix

    parent = BatchCartPoleMod(5, seed=0)
    parent.reset()
    before = parent.get_state()
    view = BatchPrefix(parent, 3)
    assert view.num_envs == 3 and view.hlsl_descriptor == parent.hlsl_descriptor
    obs, ended = view.step(np.array([1, 0, 1]), np.array([True, True, False]))
    after = parent.get_state()
    assert obs.shape == (3, 4) and ended.shape == (3,)
    np.testing.assert_array_equal(after[2:], before[2:])  # unmasked and outside copies untouched
    assert (after[:2] != before[:2]).any(axis=1).all()
    np.testing.assert_array_equal(view.get_state(), after[:3])
    np.testing.assert_array_equal(view.observe(), parent.observe()[:3])
    view.set_state(before[:3])
    np.testing.assert_array_equal(parent.get_state()[:3], before[:3])
    view.close()
    parent.step(np.zeros(5, dtype=np.int64))  # the parent still works
    with pytest.raises(ValueError, match="num_envs <= 5"):
        BatchPrefix(parent, 6)
