# rl-zoo3 hyper-parameters for PPO acting through sb3_hlsl.SkillWrapper on the position-hold task
# (python -m rl_zoo3.train --algo ppo --env CartPole-mod-hold --conf-file examples/hyperparams/ppo.yml
#  --gym-packages sb3_hlsl). The values are sb3_hlsl.skill_agent_kwargs(skill_steps, "PPO", n_envs=8)
# (tests/test_hyperparams.py checks that they agree): rl-zoo3's CartPole-v1 recipe, linear learning
# rate and clip range included, which a 10-trial Optuna study at level 1 did not beat
# (docs/downstream.md). One agent step is one decision: at level 1 PPO decides every 3 primitive
# steps (skill_steps: 3, sb3_hlsl.recommended_skill_steps("PPO", 1)), which takes it from 51-86% of
# the controller to 81-101% at 200k primitive steps. For level 2 (49 steps a decision) use the
# values in the comment block below.
# n_timesteps counts agent steps (decisions): 66,667 level-1 decisions are 200k primitive steps.
CartPole-mod-hold:
  env_wrapper:
    - sb3_hlsl.wrappers.SkillWrapper:
        model: hlsl_cartpole.zip
        level: 1
        skill_steps: 3
  policy: 'MlpPolicy'
  n_timesteps: 66667
  n_envs: 8
  n_steps: 64
  batch_size: 64
  n_epochs: 20
  gamma: 0.991379
  gae_lambda: 0.8
  learning_rate: lin_0.001
  clip_range: lin_0.2
  policy_kwargs: "dict(log_std_init=-0.5)"
# level 2 (set level: 2 above, remove skill_steps, n_timesteps: 4080):
#  n_envs: 8
#  n_steps: 8
#  batch_size: 32
#  n_epochs: 20
#  gamma: 0.868126
#  gae_lambda: 0.8
#  learning_rate: lin_0.001
#  clip_range: lin_0.2
#  policy_kwargs: "dict(log_std_init=-0.5)"
