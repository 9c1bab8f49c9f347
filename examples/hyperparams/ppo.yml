# rl-zoo3 hyper-parameters for PPO acting through sb3_hlsl.SkillWrapper on the position-hold task
# (python -m rl_zoo3.train --algo ppo --env CartPole-mod-hold --conf-file examples/hyperparams/ppo.yml
#  --gym-packages sb3_hlsl). The values are sb3_hlsl.skill_agent_kwargs(skill_steps, "PPO", n_envs=8)
# (tests/test_hyperparams.py checks that they agree): rl-zoo3's CartPole-v1 recipe, linear learning
# rate and clip range included, which a 10-trial Optuna study at level 1 did not beat
# (docs/downstream.md). One agent step is a whole skill, 7 primitive steps at level 1. For level 2 (49 steps) use the values in the comment block below.
# n_timesteps counts agent steps (skills): 28,600 level-1 skills are 200k primitive steps.
CartPole-mod-hold:
  env_wrapper:
    - sb3_hlsl.wrappers.SkillWrapper:
        model: hlsl_cartpole.zip
        level: 1
  policy: 'MlpPolicy'
  n_timesteps: 28600
  n_envs: 8
  n_steps: 32
  batch_size: 64
  n_epochs: 20
  gamma: 0.98
  gae_lambda: 0.8
  learning_rate: lin_0.001
  clip_range: lin_0.2
  policy_kwargs: "dict(log_std_init=-0.5)"
# level 2 (set level: 2 above, n_timesteps: 4080):
#  n_envs: 8
#  n_steps: 8
#  batch_size: 32
#  n_epochs: 20
#  gamma: 0.868126
#  gae_lambda: 0.8
#  learning_rate: lin_0.001
#  clip_range: lin_0.2
#  policy_kwargs: "dict(log_std_init=-0.5)"
