"""Env steps/s of Gymnasium's v5 MuJoCo envs: envpool (1 and 2 threads), Gymnasium's single env, raw mj_step.

Usage::

    python benchmarks/bench_env_mujoco.py > benchmarks/results/mujoco/bench_env_mujoco.txt

Random actions, copies reset when they fall (as HLSL's samplers do), 256 copies for the batched
paths; each figure is the best of ``--repeats`` timed windows of ``--seconds``. Needs the mujoco extra.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import mujoco
import numpy as np

from sb3_hlsl.envs.envpool_batch import EnvpoolBatchEnv

ENVS = ("Hopper-v5", "HalfCheetah-v5", "Ant-v5")


def _timed(step, seconds: float, repeats: int) -> float:
    best = 0.0
    for _ in range(repeats):
        n, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            n += step()
        best = max(best, n / (time.perf_counter() - start))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--copies", type=int, default=256)
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    print(f"mujoco {mujoco.__version__}, {args.copies} copies, best of {args.repeats} x {args.seconds} s")
    for env_id in ENVS:
        row = {}
        for threads in (1, 2):
            batch = EnvpoolBatchEnv(env_id, args.copies, seed=0, num_threads=threads)
            batch.reset()
            shape = (args.copies, *batch.action_space.shape)

            def pool_step(batch=batch, shape=shape) -> int:
                _, ended = batch.step(rng.uniform(-1, 1, shape).astype(np.float32))
                if ended.any():
                    batch.reset(ended)
                return shape[0]

            row[f"envpool_{threads}_threads"] = _timed(pool_step, args.seconds, args.repeats)
            batch.close()
        single = gym.make(env_id).unwrapped
        single.reset(seed=0)

        def single_step(single=single) -> int:
            _, _, terminated, _, _ = single.step(rng.uniform(-1, 1, single.action_space.shape))
            if terminated:
                single.reset()
            return 1

        row["gymnasium_single"] = _timed(single_step, args.seconds, args.repeats)
        model, data = single.model, mujoco.MjData(single.model)

        def raw_step(model=model, data=data, skip=single.frame_skip) -> int:
            mujoco.mj_step(model, data, nstep=skip)
            return 1

        row["raw_mj_step"] = _timed(raw_step, args.seconds, args.repeats)
        print(env_id, "  ".join(f"{k} {v:,.0f}/s" for k, v in row.items()), flush=True)


if __name__ == "__main__":
    main()
