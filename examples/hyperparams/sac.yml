# rl-zoo3 hyper-parameters for SAC acting through sb3_hlsl.SkillWrapper on CartPole-mod:
# The values are sb3_hlsl.skill_agent_kwargs(skill_steps, "SAC") (tests/test_hyperparams.py checks
# that they agree): one agent step is a whole skill, 49 primitive steps at level 2, so the
# discount and the batch sizes are set per skill. For level 3 (490 steps) use the values in
# the comment block below. n_timesteps counts agent steps (skills).
CartPole-mod:
  env_wrapper:
    - sb3_hlsl.wrappers.SkillWrapper:
        model: hlsl_cartpole.zip
        level: 2
  policy: 'MlpPolicy'
  n_timesteps: 2000
  learning_starts: 50
  batch_size: 64
  buffer_size: 100000
  train_freq: 1
  gradient_steps: 1
  gamma: 0.932065
  learning_rate: 0.001
# level 3 (set level: 3 above):
#  learning_starts: 50
#  batch_size: 64
#  buffer_size: 100000
#  train_freq: 1
#  gradient_steps: 1
#  gamma: 0.494839
#  learning_rate: 0.001
