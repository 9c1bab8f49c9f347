"""Env-steps per second of the NumPy batches (CartPole-mod, Pendulum, MountainCarContinuous) vs Gymnasium.

HLSL takes ~10^8 env steps per training run (docs/algorithm.md, section 7), so the samplers step a
batch of 400-6400 copies at once. This script measures what that buys on ONE core:

- ``CartPoleModEnv`` stepped in a Python loop (what a naive port would do);
- ``BatchCartPoleMod.step(actions)`` (mask=None, the samplers' hot path) at B = 1, 400, 6400, with
  the ended copies reset after each step (``reset(mask)``), as the samplers' reset mode does;
- the same at B = 6400 with a random 75 % mask (the stop mode's masked path);
- Gymnasium's ``CartPoleEnv`` in a Python loop, the reference the CartPole ratios are taken against;
- continuous control: ``BatchPendulum`` and ``BatchMountainCarContinuous`` at B = 1, 64, 400, 4096
  (random float32 actions in the box, their registered time limits, ended copies reset after each
  step), each against its Gymnasium env (``PendulumEnv`` / ``Continuous_MountainCarEnv``) stepped
  in a Python loop with the same actions and limit.

Everything runs single-threaded: ``OMP_NUM_THREADS=1`` etc. are set before NumPy is imported (NumPy's
element-wise ufuncs are single-threaded anyway; this keeps BLAS from spinning up threads), and
``--pin`` additionally pins the process to one CPU.

Usage: ``python benchmarks/bench_env.py [--envs all|cartpole|continuous] [--single-steps N]
[--batch1-calls N] [--batch-env-steps N]`` (defaults run in well under a minute per family).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from gymnasium.envs.classic_control.cartpole import CartPoleEnv  # noqa: E402
from gymnasium.envs.classic_control.continuous_mountain_car import Continuous_MountainCarEnv  # noqa: E402
from gymnasium.envs.classic_control.pendulum import PendulumEnv  # noqa: E402

from sb3_hlsl.envs.cartpole_mod import BatchCartPoleMod, CartPoleModEnv  # noqa: E402
from sb3_hlsl.envs.continuous_batch import ContinuousBatchEnv  # noqa: E402
from sb3_hlsl.envs.mountain_car_batch import BatchMountainCarContinuous  # noqa: E402
from sb3_hlsl.envs.pendulum_batch import BatchPendulum  # noqa: E402

ACTION_POOL = 64  # distinct random action rows, cycled (keeps memory small at B = 6400)
#: the continuous twins, their Gymnasium env and registered time limit
CONTINUOUS: tuple[tuple[str, type[ContinuousBatchEnv], type, int], ...] = (
    ("Pendulum", BatchPendulum, PendulumEnv, 200),
    ("MountainCarContinuous", BatchMountainCarContinuous, Continuous_MountainCarEnv, 999),
)
CONTINUOUS_SIZES = (1, 64, 400, 4096)


def bench_single(env_cls: type, steps: int, seed: int) -> float:
    """Env-steps/s of one env stepped in a Python loop, resetting when the pole falls."""
    env = env_cls()
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(0, 2, size=steps).tolist()
    t0 = time.perf_counter()
    for a in actions:
        terminated = env.step(a)[2]
        if terminated:
            env.reset()
    dt = time.perf_counter() - t0
    return steps / dt


def bench_batch(num_envs: int, calls: int, seed: int, mask_fraction: float | None = None) -> float:
    """Env-steps/s of ``BatchCartPoleMod.step`` (copies stepped per second), resetting ended copies."""
    batch = BatchCartPoleMod(num_envs, seed=seed)
    batch.reset()
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, 2, size=(ACTION_POOL, num_envs))
    masks = None if mask_fraction is None else rng.random((ACTION_POOL, num_envs)) < mask_fraction
    stepped = 0
    t0 = time.perf_counter()
    for k in range(calls):
        if masks is None:
            _, terminated = batch.step(actions[k % ACTION_POOL])
            stepped += num_envs
        else:
            m = masks[k % ACTION_POOL]
            _, terminated = batch.step(actions[k % ACTION_POOL], m)
            stepped += int(np.count_nonzero(m))
        if terminated.any():
            batch.reset(terminated)
    dt = time.perf_counter() - t0
    return stepped / dt


def bench_single_box(env_cls: type, steps: int, seed: int, limit: int) -> float:
    """Env-steps/s of one continuous Gymnasium env in a Python loop (float32 box actions, reset at its end)."""
    env = env_cls()
    env.reset(seed=seed)
    space = env.action_space
    draws = np.random.default_rng(seed).uniform(space.low, space.high, size=(steps, *space.shape))
    actions = list(draws.astype(np.float32))
    t = 0
    t0 = time.perf_counter()
    for a in actions:
        terminated = env.step(a)[2]
        t += 1
        if terminated or t >= limit:
            env.reset()
            t = 0
    return steps / (time.perf_counter() - t0)


def bench_batch_box(batch_cls: type[ContinuousBatchEnv], num_envs: int, calls: int, seed: int, limit: int) -> float:
    """Env-steps/s of a continuous twin's ``step`` (mask=None), resetting ended copies after each step."""
    batch = batch_cls(num_envs, seed=seed, max_episode_steps=limit)  # type: ignore[call-arg]
    batch.reset()
    space = batch.action_space
    actions = np.random.default_rng(seed).uniform(
        space.low, space.high, size=(ACTION_POOL, num_envs, *space.shape)
    ).astype(np.float32)
    t0 = time.perf_counter()
    for k in range(calls):
        _, terminated = batch.step(actions[k % ACTION_POOL])
        if terminated.any():
            batch.reset(terminated)
    return calls * num_envs / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--single-steps", type=int, default=200_000, help="steps for the single-env loops")
    parser.add_argument("--batch1-calls", type=int, default=100_000, help="step() calls at B = 1")
    parser.add_argument(
        "--batch-env-steps", type=int, default=30_000_000, help="env-steps per run at B = 400 and 6400"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--envs", choices=("all", "cartpole", "continuous"), default="all", help="which families")
    parser.add_argument("--pin", action="store_true", help="pin the process to one CPU (Linux)")
    args = parser.parse_args()

    if args.pin and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})

    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.processor() or platform.machine()}")
    print(f"OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}, pinned={args.pin}")

    if args.envs in ("all", "cartpole"):
        results: list[tuple[str, float]] = []
        ref = bench_single(CartPoleEnv, args.single_steps, args.seed)
        results.append(("gymnasium CartPoleEnv, Python loop", ref))
        results.append(("CartPoleModEnv, Python loop", bench_single(CartPoleModEnv, args.single_steps, args.seed)))
        results.append(("BatchCartPoleMod B=1", bench_batch(1, args.batch1_calls, args.seed)))
        for b in (400, 6400):
            results.append((f"BatchCartPoleMod B={b}", bench_batch(b, max(1, args.batch_env_steps // b), args.seed)))
        results.append(
            (
                "BatchCartPoleMod B=6400, 75% mask",
                bench_batch(6400, max(1, args.batch_env_steps // 6400), args.seed, mask_fraction=0.75),
            )
        )
        _print_table(results, ref, "vs gymnasium")

    if args.envs in ("all", "continuous"):
        for name, batch_cls, env_cls, limit in CONTINUOUS:
            ref = bench_single_box(env_cls, args.single_steps, args.seed, limit)
            rows = [(f"gymnasium {env_cls.__name__}, Python loop", ref)]
            for b in CONTINUOUS_SIZES:
                calls = args.batch1_calls if b == 1 else max(1, args.batch_env_steps // b)
                rows.append((f"{batch_cls.__name__} B={b}", bench_batch_box(batch_cls, b, calls, args.seed, limit)))
            print(f"\n{name} (time limit {limit}, random actions in the box)")
            _print_table(rows, ref, "vs gymnasium")


def _print_table(results: list[tuple[str, float]], ref: float, ratio_name: str) -> None:
    width = max(38, *(len(name) for name, _ in results))
    print(f"{'':{width}s} {'env-steps/s':>14s} {ratio_name:>13s}")
    for name, rate in results:
        ratio = rate / ref
        print(f"{name:{width}s} {rate:14,.0f} {ratio:12.{1 if ratio >= 1 else 2}f}x")


if __name__ == "__main__":
    main()
