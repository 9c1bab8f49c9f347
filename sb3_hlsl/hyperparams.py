"""Keyword arguments for PPO / SAC acting through :class:`~sb3_hlsl.wrappers.SkillWrapper`.

SB3's defaults assume one agent step is one env step. Through the wrapper one agent step is a
whole skill: 7, 49 or 490 primitive steps at levels 1-3. With PPO's default ``n_steps=2048`` a
single rollout is then 100k primitive steps at level 2 and 1M at level 3, so a normal budget gets a
handful of updates; and ``gamma=0.99`` per *skill* discounts a reward 490 steps away as if it came
after one. :func:`skill_agent_kwargs` rescales what depends on the time step:

- **discount**: a fixed discount per *primitive* step, ``gamma_step`` (default ``0.99 ** (1/7)``,
  i.e. 0.99 per primitive skill; a half-life of about 480 primitive steps), so the agent's
  ``gamma = gamma_step ** skill_steps`` (0.99, 0.932, 0.495 at levels 1-3);
- **PPO**: ``n_steps`` so that one rollout is about ``primitive_steps_per_rollout`` primitive steps
  over all envs (2048, SB3's own rollout size in env steps), but at least 8 decisions an env;
  ``batch_size`` 64, or half the rollout when that is smaller (so every update has >= 2
  minibatches), with the rollout rounded up to a multiple of it (no truncated minibatch);
  a higher learning rate (1e-3) above level 1, where there are few, informative decisions;
- **SAC**: learning starts after 50 decisions (not 100 primitive-step-sized ones: 50 skills are
  25k primitive steps at level 3), one gradient step per decision, learning rate 1e-3.

The examples use these values; ``benchmarks/bench_downstream.py`` keeps the rule its published
results were measured with (the same, without the rounding to whole minibatches). They are
starting points, not tuned per task.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["DEFAULT_GAMMA_STEP", "skill_agent_kwargs"]

#: discount per primitive step: 0.99 per 7-step primitive skill
DEFAULT_GAMMA_STEP = 0.99 ** (1.0 / 7.0)
_ALGOS = ("PPO", "SAC")


def _skill_steps(env_or_steps: Any) -> int:
    if isinstance(env_or_steps, bool):
        raise TypeError("pass a SkillWrapper (or a VecEnv of them) or its skill_steps as an int")
    steps: Any = env_or_steps
    if not isinstance(env_or_steps, int):
        envs = getattr(env_or_steps, "envs", None)  # a DummyVecEnv of SkillWrappers
        target = envs[0] if envs else env_or_steps
        steps = getattr(target, "skill_steps", None)
        if steps is None and hasattr(env_or_steps, "get_attr"):  # SubprocVecEnv
            steps = env_or_steps.get_attr("skill_steps")[0]
        if not isinstance(steps, int):
            raise TypeError(
                f"{type(env_or_steps).__name__} has no skill_steps: pass a SkillWrapper (or a VecEnv of them) or "
                "the primitive steps of one skill as an int"
            )
    if int(steps) < 1:
        raise ValueError(f"skill_steps must be >= 1, got {steps}")
    return int(steps)


def skill_agent_kwargs(
    env_or_steps: Any,
    algo: str = "PPO",
    n_envs: int = 1,
    gamma_step: float = DEFAULT_GAMMA_STEP,
    primitive_steps_per_rollout: int = 2048,
) -> dict[str, Any]:
    """Recommended SB3 keyword arguments for ``algo`` acting through a SkillWrapper.

    ::

        env = SkillWrapper(gym.make("CartPole-mod"), "hlsl.zip", level=3)
        PPO("MlpPolicy", env, **skill_agent_kwargs(env, "PPO")).learn(2_000)

    :param env_or_steps: the SkillWrapper, a VecEnv of them, or the primitive steps of one skill.
    :param algo: ``"PPO"`` or ``"SAC"``.
    :param n_envs: parallel envs (PPO: the rollout is split over them).
    :param gamma_step: discount per primitive step; the agent's is ``gamma_step ** skill_steps``.
    :param primitive_steps_per_rollout: PPO: primitive steps one rollout aims at, over all envs.
    :returns: keyword arguments (``gamma``, ``learning_rate`` and the algorithm's batch sizes).
    """
    name = algo.upper() if isinstance(algo, str) else getattr(algo, "__name__", str(algo)).upper()
    if name not in _ALGOS:
        raise ValueError(f"no recommendation for {algo!r}: use one of {', '.join(_ALGOS)}")
    if not 0.0 < gamma_step <= 1.0:
        raise ValueError(f"gamma_step must be in (0, 1], got {gamma_step}")
    if n_envs < 1 or primitive_steps_per_rollout < 1:
        raise ValueError(f"n_envs and primitive_steps_per_rollout must be >= 1, got {n_envs}, "
                         f"{primitive_steps_per_rollout}")
    steps = _skill_steps(env_or_steps)
    gamma = gamma_step**steps
    if name == "PPO":
        n_steps = max(8, primitive_steps_per_rollout // (steps * n_envs))
        if n_steps * n_envs >= 128:  # minibatches of 64: round the rollout up to a multiple of 64
            unit = 64 // math.gcd(64, n_envs)
            n_steps = -(-n_steps // unit) * unit
            batch_size = 64
        else:  # two minibatches
            n_steps += (n_steps * n_envs) % 2
            batch_size = n_steps * n_envs // 2
        return {
            "n_steps": n_steps,
            "batch_size": batch_size,
            "gamma": gamma,
            "gae_lambda": 0.95,
            "learning_rate": 1e-3 if steps > 7 else 3e-4,
        }
    return {
        "learning_starts": 50,
        "batch_size": 64,
        "buffer_size": 100_000,
        "train_freq": 1,
        "gradient_steps": 1,
        "gamma": gamma,
        "learning_rate": 1e-3,
    }
