"""Tests for the Box-action env layer: BatchPendulum, BatchMountainCarContinuous, GymBatchEnv with Box
actions, make_batch_env's routing and the unsupported-space errors.

The twins are checked against Gymnasium's own envs step for step (bit for bit), with out-of-box
actions, masks, frozen ended copies and resets.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.envs.classic_control.continuous_mountain_car import Continuous_MountainCarEnv
from gymnasium.envs.classic_control.pendulum import PendulumEnv

from sb3_hlsl.envs import (
    BatchCartPoleMod,
    BatchEnv,
    BatchMountainCarContinuous,
    BatchPendulum,
    EnvDescriptor,
    GymBatchEnv,
    env_descriptor,
    make_batch_env,
)
from sb3_hlsl.envs.descriptor import MOUNTAIN_CAR_CONTINUOUS_DESCRIPTOR, PENDULUM_DESCRIPTOR
from sb3_hlsl.envs.mountain_car_batch import mountain_car_step

PENDULUM_ID = "Pendulum-v1"
MOUNTAIN_CAR_ID = "MountainCarContinuous-v0"

Policy = Callable[[np.ndarray, np.random.Generator], np.ndarray]


def _pendulum_policy(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Torques in [-3, 3] (a third of them outside the box), float32."""
    return rng.uniform(-3.0, 3.0, size=(len(obs), 1)).astype(np.float32)


def _pump_policy(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Push along the velocity (reaches the goal within ~150 steps), often beyond the box, sometimes exactly +-1."""
    a = np.where(obs[:, 1:2] >= 0, 1.0, -1.0) * rng.choice([0.3, 0.9, 1.0, 1.7, 1e6], size=(len(obs), 1))
    a += rng.normal(0.0, 0.05, size=a.shape) * (rng.random(a.shape) < 0.5)
    return a.astype(np.float32)


def _pendulum_refs(n: int) -> list[Any]:
    return [PendulumEnv() for _ in range(n)]


def _mountain_car_refs(n: int) -> list[Any]:
    return [Continuous_MountainCarEnv() for _ in range(n)]


def _ref_obs(env: Any) -> np.ndarray:
    return env._get_obs() if isinstance(env, PendulumEnv) else np.array(env.state, dtype=np.float32)


def _run_against_gymnasium(
    twin: BatchEnv,
    refs: list[Any],
    policy: Policy,
    steps: int,
    seed: int,
    float64_every: int = 0,
    reset_p: float = 0.02,
) -> dict[str, int]:
    """Step ``twin`` and one Gymnasium env per copy side by side; assert equal obs, ends and states.

    The reference envs are stepped only where the twin should step (mask & not ended); after an end
    (or at random) the twin resets those copies and the references take the twin's new states, as a
    Gymnasium reset would have drawn them.
    """
    rng = np.random.default_rng(seed)
    n = twin.num_envs
    for env in refs:
        env.reset(seed=0)
    obs = twin.reset()
    for i, env in enumerate(refs):
        env.state = twin.get_state()[i].copy()
    ref_obs = np.stack([_ref_obs(env) for env in refs])
    np.testing.assert_array_equal(obs, ref_obs)
    ended = np.zeros(n, dtype=bool)
    counts = {"ends": 0, "resets": 0, "stepped": 0}
    for t in range(steps):
        a = policy(obs, rng)
        if float64_every and t % float64_every == 0:
            a = a.astype(np.float64) + 1e-9  # not float32 numbers: the batch casts them as the env would get them
        mask = rng.random(n) < 0.8
        before = ended.copy()
        obs, terminated = twin.step(a, mask)
        a32 = a.astype(np.float32)
        for i in np.flatnonzero(mask & ~ended):
            o, _, term, trunc, _ = refs[i].step(a32[i])
            assert not trunc
            ref_obs[i] = o
            ended[i] = term
            counts["stepped"] += 1
        np.testing.assert_array_equal(obs, ref_obs)
        np.testing.assert_array_equal(terminated, ended & mask)
        np.testing.assert_array_equal(twin.get_state(), np.stack([np.asarray(e.state, np.float64) for e in refs]))
        counts["ends"] += int(np.count_nonzero(ended & ~before))
        again = rng.random(n) < reset_p
        if t % 7 == 3:  # ended copies are frozen until reset
            frozen_obs, frozen_term = twin.step(a, ended)
            np.testing.assert_array_equal(frozen_obs, obs)
            np.testing.assert_array_equal(frozen_term, ended)
        reset = (ended & (rng.random(n) < 0.5)) | again
        if reset.any():
            obs = twin.reset(reset)
            for i in np.flatnonzero(reset):
                refs[i].state = twin.get_state()[i].copy()
                ref_obs[i] = _ref_obs(refs[i])
            np.testing.assert_array_equal(obs, ref_obs)
            ended &= ~reset
            counts["resets"] += int(reset.sum())
    return counts


# ---------------------------------------------------------------------------------------- dynamics
def test_pendulum_matches_gymnasium_step_for_step() -> None:
    twin = BatchPendulum(6, seed=3)
    counts = _run_against_gymnasium(twin, _pendulum_refs(6), _pendulum_policy, steps=300, seed=0, float64_every=5)
    assert counts["ends"] == 0  # Pendulum never terminates by itself
    assert counts["resets"] > 0 and counts["stepped"] > 1000


def test_pendulum_matches_gymnasium_with_other_gravity() -> None:
    twin = BatchPendulum.from_env(gym.make(PENDULUM_ID, g=9.81), 3, seed=1)
    assert twin.g == 9.81
    refs = [PendulumEnv(g=9.81) for _ in range(3)]
    _run_against_gymnasium(twin, refs, _pendulum_policy, steps=100, seed=1)


def test_mountain_car_matches_gymnasium_step_for_step() -> None:
    twin = BatchMountainCarContinuous(6, seed=4)
    counts = _run_against_gymnasium(
        twin, _mountain_car_refs(6), _pump_policy, steps=400, seed=2, float64_every=3, reset_p=0.003
    )
    assert counts["ends"] >= 6  # the goal is reached, so the float64 step right after a reset, the float32
    assert counts["resets"] >= 6  # steps, clipped forces and the goal test are all exercised


def test_mountain_car_matches_gymnasium_at_the_walls_and_speed_limit() -> None:
    """States near the left wall, at the speed limit and at the goal, stepped in float32 and float64."""
    rng = np.random.default_rng(5)
    n = 400
    states = np.column_stack([rng.uniform(-1.25, 0.65, n), rng.uniform(-0.075, 0.075, n)])
    states[:50, 0] = -1.2
    states[50:100, 1] = rng.choice([-0.07, 0.07], 50)
    states[100:150, 0] = rng.choice([0.45, 0.449999, 0.6], 50)
    states[150:300] = states[150:300].astype(np.float32)  # float32 numbers: the env's post-step precision
    actions = rng.choice([-1e6, -1.0, -0.99, 0.0, 0.5, 1.0, 1.0000001, 3.0], size=(n, 1)).astype(np.float32)
    for goal_velocity in (0, 0.01):
        new, terminated = mountain_car_step(states, actions, goal_velocity)
        ref = Continuous_MountainCarEnv(goal_velocity=goal_velocity)
        ref.reset(seed=0)
        for i in range(n):
            ref.state = states[i].astype(np.float32) if i in range(150, 300) else states[i].copy()
            _, _, term, _, _ = ref.step(actions[i])
            np.testing.assert_array_equal(new[i], ref.state)
            assert terminated[i] == term, i
        assert terminated.any() and not terminated.all()


def test_mountain_car_state_round_trip_continues_exactly() -> None:
    """A copy restarted from another's get_state() follows the same trajectory (float32 and float64 states)."""
    a = BatchMountainCarContinuous(4, seed=0)
    b = BatchMountainCarContinuous(4, seed=99)
    a.reset()
    rng = np.random.default_rng(0)
    for step in range(60):
        if step in (0, 25):  # a fresh (float64) state, then a stepped (float32) one
            b.set_state(a.get_state())
        actions = rng.uniform(-1.5, 1.5, size=(4, 1))
        oa, ta = a.step(actions)
        ob, tb = b.step(actions)
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ta, tb)
        np.testing.assert_array_equal(a.get_state(), b.get_state())


# ---------------------------------------------------------------------------------------- resets
@pytest.mark.parametrize(
    ("twin_cls", "ref_cls"), [(BatchPendulum, PendulumEnv), (BatchMountainCarContinuous, Continuous_MountainCarEnv)]
)
def test_single_copy_resets_equal_gymnasium_resets(twin_cls: type, ref_cls: type) -> None:
    twin, ref = twin_cls(1, seed=123), ref_cls()
    for k in range(5):
        obs = twin.reset()
        ref_obs, _ = ref.reset(seed=123 if k == 0 else None)
        np.testing.assert_array_equal(obs[0], ref_obs)
        np.testing.assert_array_equal(twin.get_state()[0], ref.state)


def test_reset_distributions() -> None:
    pend = BatchPendulum(20000, seed=0)
    pend.reset()
    th, thdot = pend.get_state().T
    assert th.min() >= -np.pi and th.max() < np.pi and thdot.min() >= -1.0 and thdot.max() < 1.0
    assert th.min() < -3.1 and th.max() > 3.1 and abs(th.mean()) < 0.05 and abs(thdot.mean()) < 0.02
    assert np.std(th) == pytest.approx(2 * np.pi / np.sqrt(12), rel=0.02)
    car = BatchMountainCarContinuous(20000, seed=0)
    obs = car.reset()
    pos, vel = car.get_state().T
    assert pos.min() >= -0.6 and pos.max() < -0.4 and np.all(vel == 0.0)
    assert pos.min() < -0.599 and pos.max() > -0.401 and pos.mean() == pytest.approx(-0.5, abs=0.002)
    np.testing.assert_array_equal(obs, car.get_state().astype(np.float32))
    # a masked reset redraws only the masked rows; re-seeding repeats the draws
    before = car.get_state()
    mask = np.zeros(20000, dtype=bool)
    mask[::3] = True
    car.reset(mask)
    after = car.get_state()
    np.testing.assert_array_equal(after[~mask], before[~mask])
    assert np.all(after[mask, 0] != before[mask, 0])
    car.seed(0)
    car.reset()
    np.testing.assert_array_equal(car.get_state(), before)


# ---------------------------------------------------------------------------------------- time limits
def test_time_limit_ends_and_freezes() -> None:
    twin = make_batch_env(PENDULUM_ID, 3, seed=0)
    assert isinstance(twin, BatchPendulum) and twin.max_episode_steps == 200
    twin.reset()
    zeros = np.zeros((3, 1), dtype=np.float32)
    half = np.array([True, True, False])
    for _ in range(150):
        _, terminated = twin.step(zeros, half)  # copy 2 does not step: its counter stays at 0
        assert not terminated.any()
    for k in range(50):
        obs, terminated = twin.step(zeros)
        np.testing.assert_array_equal(terminated, [k == 49, k == 49, False])
    frozen = twin.get_state()
    obs2, terminated = twin.step(np.ones((3, 1)))
    np.testing.assert_array_equal(terminated, [True, True, False])
    np.testing.assert_array_equal(twin.get_state()[:2], frozen[:2])
    np.testing.assert_array_equal(obs2[:2], obs[:2])
    twin.reset(np.array([True, False, False]))  # a reset restarts the counter
    for _ in range(150):
        _, terminated = twin.step(zeros)
    np.testing.assert_array_equal(terminated, [False, True, True])


def test_time_limit_of_mountain_car_and_none() -> None:
    car = make_batch_env(MOUNTAIN_CAR_ID, 2, seed=0)
    assert isinstance(car, BatchMountainCarContinuous) and car.max_episode_steps == 999
    car.reset()
    still = np.zeros((2, 1))  # no force: the car never reaches the goal
    ends = [car.step(still)[1].copy() for _ in range(999)]
    assert not np.any(ends[:998]) and np.all(ends[998])
    unlimited = make_batch_env(MOUNTAIN_CAR_ID, 2, seed=0, time_limit=False)
    assert isinstance(unlimited, BatchMountainCarContinuous) and unlimited.max_episode_steps is None
    unlimited.reset()
    assert not any(unlimited.step(still)[1].any() for _ in range(1200))
    with pytest.raises(ValueError, match="max_episode_steps"):
        BatchPendulum(2, max_episode_steps=0)


# ---------------------------------------------------------------------------------------- state access
@pytest.mark.parametrize("twin_cls", [BatchPendulum, BatchMountainCarContinuous])
def test_get_set_state_round_trip_and_validation(twin_cls: type) -> None:
    twin = twin_cls(4, seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        twin.step(np.zeros((4, 1)))
    with pytest.raises(RuntimeError, match="reset"):
        twin.get_state()
    twin.reset()
    twin.step(np.full((4, 1), 0.5))
    saved, saved_obs = twin.get_state(), twin.observe()
    assert saved.dtype == np.float64 and saved.shape == (4, 2)
    assert saved_obs.dtype == np.float32 and saved_obs.shape == (4, twin.observation_space.shape[0])
    for _ in range(5):
        twin.step(np.full((4, 1), -0.7))
    np.testing.assert_array_equal(twin.set_state(saved), saved_obs)
    np.testing.assert_array_equal(twin.get_state(), saved)
    other = saved + 0.01
    mask = np.array([False, True, False, True])
    out = twin.set_state(other, mask)
    np.testing.assert_array_equal(twin.get_state()[mask], other[mask])
    np.testing.assert_array_equal(twin.get_state()[~mask], saved[~mask])
    np.testing.assert_array_equal(out, twin.observe())
    names = ", ".join(twin.state_names)
    with pytest.raises(ValueError, match=rf"shape \(4, 2\) \({names} per copy\)"):
        twin.set_state(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="finite"):
        twin.set_state(np.full((4, 2), np.nan))
    with pytest.raises(ValueError, match=r"actions must have shape \(4, 1\)"):
        twin.step(np.zeros(4))
    with pytest.raises(ValueError, match="float array"):
        twin.step(np.zeros((4, 1), dtype=np.int64))
    with pytest.raises(ValueError, match="NaN"):
        twin.step(np.array([[0.0], [np.nan], [0.0], [0.0]]))
    with pytest.raises(ValueError, match=r"mask must have shape \(4,\)"):
        twin.step(np.zeros((4, 1)), np.ones(3, dtype=bool))
    assert isinstance(twin, BatchEnv)


def test_from_env_checks_the_env() -> None:
    with pytest.raises(TypeError, match="PendulumEnv"):
        BatchPendulum.from_env(gym.make(MOUNTAIN_CAR_ID), 2)
    with pytest.raises(TypeError, match="Continuous_MountainCarEnv"):
        BatchMountainCarContinuous.from_env(gym.make(PENDULUM_ID), 2)
    odd = gym.make(PENDULUM_ID)
    odd.unwrapped.max_speed = 10  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="max_speed"):
        BatchPendulum.from_env(odd, 2)
    car = BatchMountainCarContinuous.from_env(gym.make(MOUNTAIN_CAR_ID, goal_velocity=0.01), 2)
    assert car.goal_velocity == 0.01


# ---------------------------------------------------------------------------------------- routing
def test_make_batch_env_routing() -> None:
    from stable_baselines3.common.monitor import Monitor

    cases: list[tuple[Any, type, int | None]] = [
        (PENDULUM_ID, BatchPendulum, 200),
        (MOUNTAIN_CAR_ID, BatchMountainCarContinuous, 999),
        (gym.make(PENDULUM_ID), BatchPendulum, 200),
        (Monitor(gym.make(MOUNTAIN_CAR_ID)), BatchMountainCarContinuous, 999),
        (gym.make(PENDULUM_ID, max_episode_steps=50), BatchPendulum, 50),
        (gym.wrappers.TimeLimit(gym.make(MOUNTAIN_CAR_ID), 30), BatchMountainCarContinuous, 30),
        (lambda: gym.make(PENDULUM_ID, g=9.0), BatchPendulum, 200),
        (PendulumEnv, BatchPendulum, None),  # a factory without a TimeLimit
    ]
    for env, cls, limit in cases:
        batch = make_batch_env(env, 3, seed=0)
        assert type(batch) is cls, env
        assert batch.max_episode_steps == limit, env
        assert batch.num_envs == 3
        assert make_batch_env(env, 3, time_limit=False).max_episode_steps is None  # type: ignore[attr-defined]
    assert make_batch_env(lambda: gym.make(PENDULUM_ID, g=9.0), 2).g == 9.0  # type: ignore[attr-defined]
    assert make_batch_env(gym.make(MOUNTAIN_CAR_ID, goal_velocity=0.02), 2).goal_velocity == 0.02  # type: ignore[attr-defined]
    # wrappers that change what an action or an observation is keep the Gymnasium env
    unit = np.float32(1)
    rescaled = make_batch_env(gym.wrappers.RescaleAction(gym.make(PENDULUM_ID), -unit, unit), 2, seed=0)
    assert isinstance(rescaled, GymBatchEnv) and rescaled.action_space.shape == (1,)
    assert isinstance(make_batch_env(gym.wrappers.TransformObservation(
        gym.make(MOUNTAIN_CAR_ID), lambda o: 2 * o, gym.make(MOUNTAIN_CAR_ID).observation_space), 2), GymBatchEnv)

    class Subclassed(PendulumEnv):
        pass

    assert isinstance(make_batch_env(Subclassed, 2), GymBatchEnv)  # may step differently: no twin
    assert isinstance(make_batch_env("sb3_hlsl:CartPole-mod", 2), BatchCartPoleMod)  # untouched


def test_descriptors() -> None:
    assert BatchPendulum(1).hlsl_descriptor == PENDULUM_DESCRIPTOR == EnvDescriptor((0, 1, 2))
    assert PENDULUM_DESCRIPTOR.position_dim is None and PENDULUM_DESCRIPTOR.angle_dim is None
    car = BatchMountainCarContinuous(1).hlsl_descriptor
    assert car == MOUNTAIN_CAR_CONTINUOUS_DESCRIPTOR == EnvDescriptor((0, 1), position_dim=0, velocity_dim=1)
    # the Gymnasium env reports what its twin reports, through wrappers and through GymBatchEnv
    assert env_descriptor(PENDULUM_ID) == PENDULUM_DESCRIPTOR
    assert env_descriptor(gym.make(MOUNTAIN_CAR_ID)) == car
    assert GymBatchEnv(MOUNTAIN_CAR_ID, 1).hlsl_descriptor == car
    flipped = gym.wrappers.TransformObservation(
        gym.make(MOUNTAIN_CAR_ID), lambda o: o[::-1], spaces.Box(-1, 1, (2,), np.float32)
    )
    assert env_descriptor(flipped) == EnvDescriptor.generic(2)  # observations changed: nothing claimed


# ---------------------------------------------------------------------------------------- GymBatchEnv
@pytest.mark.parametrize(
    ("env_id", "policy", "steps"), [(PENDULUM_ID, _pendulum_policy, 450), (MOUNTAIN_CAR_ID, _pump_policy, 300)]
)
def test_gym_batch_env_box_actions_agree_with_twin(env_id: str, policy: Policy, steps: int) -> None:
    n = 4
    slow = GymBatchEnv(env_id, n, seed=0)
    fast = make_batch_env(env_id, n, seed=1)
    assert isinstance(slow.action_space, spaces.Box) and slow.action_space == fast.action_space
    assert slow.observation_space == fast.observation_space
    rng = np.random.default_rng(7)
    slow.reset()
    obs = fast.reset()
    np.testing.assert_array_equal(slow.set_state(fast.get_state()), obs)
    n_ends = 0
    for t in range(steps):
        a = policy(obs, rng)
        if t % 4 == 0:
            a = a.astype(np.float64)
        mask = rng.random(n) < 0.9
        obs, terminated = fast.step(a, mask)
        slow_obs, slow_terminated = slow.step(a, mask)
        np.testing.assert_array_equal(slow_obs, obs)
        np.testing.assert_array_equal(slow_terminated, terminated)
        np.testing.assert_array_equal(slow.get_state(), fast.get_state())
        if t == steps // 3:  # a mid-episode (float32 for MountainCar) state written into both
            state = fast.get_state()[::-1].copy()
            np.testing.assert_array_equal(slow.set_state(state), fast.set_state(state))
        if terminated.any():
            n_ends += int(terminated.sum())
            obs = fast.reset(terminated)
            np.testing.assert_array_equal(slow.set_state(fast.get_state(), terminated), obs)
    assert n_ends >= n  # Pendulum: its 200-step limit; MountainCar: the goal
    with pytest.raises(ValueError, match=r"actions must have shape \(4, 1\)"):
        slow.step(np.zeros(n))
    with pytest.raises(ValueError, match="float array"):
        slow.step(np.zeros((n, 1), dtype=np.int32))
    with pytest.raises(ValueError, match="NaN"):
        slow.step(np.full((n, 1), np.nan))
    slow.close()


# ---------------------------------------------------------------------------------------- bad spaces
class _SpaceEnv(gym.Env):
    """An env with the given spaces and nothing else (for the space checks)."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        self.observation_space = observation_space
        self.action_space = action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        return self.observation_space.sample(), 0.0, False, False, {}


FLAT = spaces.Box(-1.0, 1.0, (3,), np.float32)


@pytest.mark.parametrize(
    ("observation_space", "action_space", "needle"),
    [
        (spaces.Dict({"x": FLAT}), spaces.Discrete(2), r"Dict observation space.*FlattenObservation"),
        (spaces.Tuple((FLAT, FLAT)), spaces.Box(-1, 1, (2,)), r"Tuple observation space.*FlattenObservation"),
        (spaces.Box(0, 255, (64, 64, 3), np.uint8), spaces.Discrete(2), r"image-like.*\(64, 64, 3\).*features"),
        (spaces.Discrete(5), spaces.Discrete(2), r"1-D Box observation space.*FlattenObservation.*one-hot"),
        (FLAT, spaces.MultiDiscrete([2, 3]), r"MultiDiscrete action space.*one categorical.*Discrete\(prod"),
        (FLAT, spaces.MultiBinary(4), r"MultiBinary action space.*one categorical"),
        (FLAT, spaces.Box(-np.inf, np.inf, (2,), np.float32), r"unbounded action space Box\(-inf, inf.*Transform"),
        (FLAT, spaces.Box(np.float32([-1.0, 0.0]), np.float32([1.0, np.inf])), r"unbounded.*ClipAction cannot"),
        (FLAT, spaces.Box(-1.0, 1.0, (2, 2), np.float32), r"Box action space .*shape \(2, 2\).*ActionWrapper"),
        (FLAT, spaces.Box(-3, 3, (2,), np.int64), r"dtype int64.*ActionWrapper"),
        (FLAT, spaces.Tuple((spaces.Discrete(2), spaces.Discrete(2))), r"Discrete action space or a 1-D Box"),
    ],
)
def test_every_bad_space_is_one_clear_error(
    observation_space: spaces.Space, action_space: spaces.Space, needle: str
) -> None:
    def factory() -> gym.Env:
        return _SpaceEnv(observation_space, action_space)

    supported = "HLSL supports a Discrete or a 1-D float Box action space with finite bounds, and a 1-D Box"
    builds = (lambda: GymBatchEnv(factory, 2), lambda: make_batch_env(factory, 2), lambda: make_batch_env(factory(), 2))
    for build in builds:
        with pytest.raises(TypeError, match=needle) as caught:
            build()
        if not isinstance(action_space, spaces.Tuple):
            assert supported in str(caught.value)


def test_finite_box_custom_env_works_through_gym_batch_env() -> None:
    batch = GymBatchEnv(lambda: _SpaceEnv(FLAT, spaces.Box(-1.0, 1.0, (2,), np.float32)), 3, seed=0)
    assert batch.reset().shape == (3, 3)
    obs, terminated = batch.step(np.array([[0.5, -0.5], [2.0, 0.0], [0.0, 0.0]]))
    assert obs.shape == (3, 3) and not terminated.any()
    assert batch.hlsl_descriptor == EnvDescriptor.generic(3)
