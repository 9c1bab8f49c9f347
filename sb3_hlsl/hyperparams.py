"""Keyword arguments for SAC / PPO acting through :class:`~sb3_hlsl.wrappers.SkillWrapper`.

SB3's defaults assume one agent step is one env step. Through the wrapper one agent step is a
whole skill: 7, 49 or 490 primitive steps at levels 1-3. With PPO's default ``n_steps=2048`` a
single rollout is then 100k primitive steps at level 2 and 1M at level 3, so a normal budget gets a
handful of updates; and ``gamma=0.99`` per *skill* discounts a reward 490 steps away as if it came
after one. :func:`skill_agent_kwargs` rescales what depends on the time step, with values measured
on the position-hold task (docs/downstream.md; ``experiments/tune_skill_agents.py`` re-derives them):

- **discount**: a fixed discount per *primitive* step, ``gamma_step``, so the agent's
  ``gamma = gamma_step ** skill_steps``: SAC 0.99 per 7 primitive steps (``0.99 ** (1/7)``), PPO
  0.98 per 7 (rl-zoo3's CartPole-v1 value at level 1);
- **SAC** (the default recommendation: an agent over skills makes few decisions per primitive
  step, and an off-policy learner reuses each of them): learning starts after 50 decisions (not
  100 primitive-step-sized ones: 50 skills are 25k primitive steps at level 3), one gradient step
  per 7 primitive steps of the skill, up to 8 (1 at level 1, 7 at level 2: sample reuse, so a
  level-2 agent gets as many updates per primitive step as a level-1 one), learning rate 1e-3,
  batches of 64;
- **PPO**: rl-zoo3's CartPole-v1 recipe, which a 10-trial Optuna study at level 1 did not beat:
  ``n_steps`` so that one rollout is about ``primitive_steps_per_rollout`` (2048) primitive steps
  over all envs, rounded down to a power of two (32 per env for 8 envs at level 1, the recommended
  setting), at least 8 decisions an env; minibatches of 64 (or half the rollout when that is
  smaller); 20 epochs; ``gae_lambda`` 0.8; ``log_std_init`` -0.5; and, as rl-zoo3 has them, the
  learning rate 1e-3 and the clip range 0.2 both decayed linearly to 0 (``lin_1e-3``,
  ``lin_0.2``). Over five agent seeds on three models the mean return is the same as with constant
  values, within noise, but late updates undo a good policy less (the worst drop from 100k to 200k
  primitive steps: 86 against 216; docs/downstream.md). SB3 decays a schedule over ``learn``'s
  ``total_timesteps``, which counts decisions: pass the primitive budget divided by
  ``skill_steps`` (``learn(200_000 // env.skill_steps)``), as rl-zoo3's ``n_timesteps`` in the
  yaml does;
- **PPO's decision interval**: at level 1, decide every 3 primitive steps instead of every 7
  (``SkillWrapper(..., skill_steps=recommended_skill_steps("PPO", 1))``: the first 3 steps of the
  chosen 7-step skill). An on-policy learner uses each decision once, and 200k primitive steps
  are 28.5k decisions at 7 steps, too few for PPO (it is still rising at the end on one model and
  settles below the controller on another); at 3 steps they are 66.7k, and PPO's mean return
  over five agent seeds rises from 51-86% of the controller to 81-101% on three models, the skills
  and the budget unchanged (14 of 15 runs at 850-924; one never learned; docs/downstream.md).
- **SAC's decision interval at level 2**: decide every 7 primitive steps instead of holding a
  level-2 skill for its 49 (``skill_steps=recommended_skill_steps("SAC", 2)``: the agent picks a
  level-2 code, runs its first level-1 skill and decides again). Held for 49 steps, a level-2
  skill that the planner can use well is not always one SAC learns to use: on one of two models
  with a level-2 planner share >= 95% SAC got 45% of the controller at 200k primitive steps. Every
  7 steps it gets 78% there at 200k and 85% at 500k, and 100% (against 95%) on the other model
  (five agent seeds each; docs/downstream.md). With one gradient step per decision the compute per
  primitive step is the same as at 49 steps with 7. Not on sparse tasks: there whole skills keep
  the goal few decisions away (``recommended_skill_steps("SAC", 2, sparse=True)`` is None).

The examples and the rl-zoo3 yamls in ``examples/hyperparams`` use these values.
"""

from __future__ import annotations

import math
from typing import Any

from stable_baselines3.common.utils import LinearSchedule

__all__ = [
    "DEFAULT_GAMMA_STEP", "PPO_GAMMA_STEP", "PPO_LEVEL1_SKILL_STEPS", "RECOMMENDED_PPO_ENVS", "SAC_LEVEL2_SKILL_STEPS",
    "learn_timesteps", "recommended_skill_steps", "skill_agent_kwargs",
]

#: SAC's discount per primitive step: 0.99 per 7-step primitive skill
DEFAULT_GAMMA_STEP = 0.99 ** (1.0 / 7.0)
#: PPO's discount per primitive step: 0.98 per 7-step primitive skill (rl-zoo3's CartPole-v1 gamma)
PPO_GAMMA_STEP = 0.98 ** (1.0 / 7.0)
#: the number of envs PPO's settings were tuned with (``make_vec_env(..., n_envs=8)``)
RECOMMENDED_PPO_ENVS = 8
#: PPO's primitive steps per decision over level-1 skills (the skill's own horizon is 7)
PPO_LEVEL1_SKILL_STEPS = 3
#: SAC's primitive steps per decision over level-2 skills (their horizon is 49): one level-1 skill
SAC_LEVEL2_SKILL_STEPS = 7
_ALGOS = ("PPO", "SAC")


def _algo_name(algo: Any) -> str:
    """"SAC" or "PPO" from a name in any case or the SB3 class itself; else a ValueError."""
    name = algo.upper() if isinstance(algo, str) else getattr(algo, "__name__", str(algo)).upper()
    if name not in _ALGOS:
        raise ValueError(f"no recommendation for {algo!r}: use one of {', '.join(_ALGOS)}")
    return name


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


def recommended_skill_steps(algo: Any, level: int, sparse: bool = False) -> int | None:
    """The ``skill_steps`` to give :class:`~sb3_hlsl.wrappers.SkillWrapper` for ``algo`` at ``level``.

    ::

        env = SkillWrapper(Monitor(gym.make("CartPole-mod-hold")), "hlsl.zip", level=1,
                           skill_steps=recommended_skill_steps("PPO", 1))

    PPO at level 1: :data:`PPO_LEVEL1_SKILL_STEPS` (3), so that the on-policy learner gets 2.3x the
    decisions of the same primitive budget. SAC at level 2: :data:`SAC_LEVEL2_SKILL_STEPS` (7), one
    level-1 skill of the chosen level-2 skill before the next decision, which turned a model SAC
    could not use at 49 steps (45% of the controller at 200k) into one it can (78%; 85% at 500k).
    Everything else: None, the wrapper's default (the level's own horizon, 7 / 49 / 490 primitive
    steps); SAC reuses its decisions and gets 89-100% of the controller at level 1 with whole
    skills. Not measured: PPO's interval at levels 2-3 (at level 2 PPO gets 15% every 7 steps, SAC
    is the agent there) and any agent's at level 3.

    A sparse task turns the level-2 advice around: with a reward only at the goal, seven times the
    decisions means seven times the steps to assign credit over, and SAC over level 2 succeeds on
    sparse travel to 10 m on every run with whole skills but rarely every 7 steps (docs/downstream.md),
    so ``sparse=True`` keeps SAC's level-2 skills whole. PPO's interval on sparse tasks was not
    measured; it gets the shaped-task value.

    :param algo: ``"SAC"`` or ``"PPO"`` (or the SB3 class).
    :param level: the skill level the wrapper acts at (>= 1).
    :param sparse: the task rewards only at a goal (``CartPole-mod-travel``, ``-hold-sparse``).
    """
    name = _algo_name(algo)
    if isinstance(level, bool) or not isinstance(level, int) or level < 1:
        raise ValueError(f"level must be an int >= 1 (a skill level), got {level!r}")
    if name == "PPO" and level == 1:
        return PPO_LEVEL1_SKILL_STEPS
    return SAC_LEVEL2_SKILL_STEPS if name == "SAC" and level == 2 and not sparse else None


def skill_agent_kwargs(
    env_or_steps: Any,
    algo: str = "SAC",
    n_envs: int = 1,
    gamma_step: float | None = None,
    primitive_steps_per_rollout: int = 2048,
) -> dict[str, Any]:
    """Recommended SB3 keyword arguments for ``algo`` acting through a SkillWrapper.

    ::

        env = SkillWrapper(Monitor(gym.make("CartPole-mod-hold")), "hlsl.zip", level=1)
        SAC("MlpPolicy", env, **skill_agent_kwargs(env, "SAC")).learn(15_000)

        vec = make_vec_env(lambda: SkillWrapper(...), n_envs=8)
        PPO("MlpPolicy", vec, **skill_agent_kwargs(vec, "PPO", n_envs=8))

    :param env_or_steps: the SkillWrapper, a VecEnv of them, or the primitive steps of one skill.
    :param algo: ``"SAC"`` (the default recommendation) or ``"PPO"``.
    :param n_envs: parallel envs (PPO: the rollout is split over them; 8 is what was tuned).
    :param gamma_step: discount per primitive step; the agent's is ``gamma_step ** skill_steps``
        (None: the algorithm's, :data:`DEFAULT_GAMMA_STEP` for SAC, :data:`PPO_GAMMA_STEP` for PPO).
    :param primitive_steps_per_rollout: PPO: primitive steps one rollout aims at, over all envs.
    :returns: keyword arguments (``gamma``, ``learning_rate``, the algorithm's batch sizes and, for
        PPO, ``clip_range`` and ``policy_kwargs``; PPO's two schedules decay over ``learn``'s
        ``total_timesteps``, counted in decisions).
    """
    name = _algo_name(algo)
    if gamma_step is None:
        gamma_step = PPO_GAMMA_STEP if name == "PPO" else DEFAULT_GAMMA_STEP
    if not 0.0 < gamma_step <= 1.0:
        raise ValueError(f"gamma_step must be in (0, 1], got {gamma_step}")
    if n_envs < 1 or primitive_steps_per_rollout < 1:
        raise ValueError(f"n_envs and primitive_steps_per_rollout must be >= 1, got {n_envs}, "
                         f"{primitive_steps_per_rollout}")
    steps = _skill_steps(env_or_steps)
    gamma = gamma_step**steps
    if name == "PPO":
        per_env = primitive_steps_per_rollout // (steps * n_envs)
        n_steps = max(8, 2 ** int(math.log2(per_env)) if per_env >= 1 else 1)
        # whole minibatches of 64, or two minibatches of a smaller (always even) rollout
        batch_size = 64 if n_steps * n_envs >= 128 else n_steps * n_envs // 2
        return {
            "n_steps": n_steps,
            "batch_size": batch_size,
            "n_epochs": 20,
            "gamma": gamma,
            "gae_lambda": 0.8,
            "learning_rate": LinearSchedule(1e-3, 0.0, 1.0),  # rl-zoo3's lin_1e-3
            "clip_range": LinearSchedule(0.2, 0.0, 1.0),  # rl-zoo3's lin_0.2
            "policy_kwargs": {"log_std_init": -0.5},
        }
    return {
        "learning_starts": 50,
        "batch_size": 64,
        "buffer_size": 100_000,
        "train_freq": 1,
        "gradient_steps": min(8, max(1, round(steps / 7))),
        "gamma": gamma,
        "learning_rate": 1e-3,
    }


def learn_timesteps(settings: Any, budget: int, skill_steps: int) -> int:
    """``total_timesteps`` for ``learn`` over a SkillWrapper: the primitive budget, or decisions for a schedule.

    SB3 decays a schedule over ``total_timesteps``, which counts agent steps (decisions). With a
    schedule (PPO's recommended ``learning_rate`` and ``clip_range``) the run gets
    ``ceil(budget / skill_steps)`` decisions, as rl-zoo3's ``n_timesteps`` would, so the schedule
    reaches its end. Without one the decision count does not matter: the primitive budget
    (:class:`~sb3_hlsl.wrappers.PrimitiveStepBudget`) alone ends the run, also when falls make
    decisions shorter than ``skill_steps``.

    :param settings: the agent's keyword arguments, or the agent itself (its attributes).
    :param budget: primitive env steps.
    :param skill_steps: primitive steps of one decision.
    """
    values = settings if isinstance(settings, dict) else vars(settings)
    scheduled = any(callable(values.get(key)) for key in ("learning_rate", "clip_range"))
    return -(-int(budget) // int(skill_steps)) if scheduled else int(budget)
