# rl-zoo3 hyper-parameters for SAC acting through sb3_hlsl.SkillWrapper on the position-hold task
# (python -m rl_zoo3.train --algo sac --env CartPole-mod-hold --conf-file examples/hyperparams/sac.yml
#  --gym-packages sb3_hlsl). The values are sb3_hlsl.skill_agent_kwargs(skill_steps, "SAC")
# (tests/test_hyperparams.py checks that they agree): one agent step is a whole skill, 7 primitive
# steps at level 1, so the discount is set per skill. SAC over level 1 is the recommended agent on
# hold (docs/downstream.md: 89-100% of the LQR controller within 200k primitive steps). For level 2
# use the comment block below: a decision every 7 primitive steps (the first level-1 skill of the
# chosen level-2 skill; sb3_hlsl.recommended_skill_steps("SAC", 2)) rather than the whole 49-step
# skill, 78-100% of the controller at 200k where whole skills gave 45-95%. n_timesteps counts agent
# steps (decisions): 28,600 decisions of 7 primitive steps are 200k primitive steps.
CartPole-mod-hold:
  env_wrapper:
    - sb3_hlsl.wrappers.SkillWrapper:
        model: hlsl_cartpole.zip
        level: 1
  policy: 'MlpPolicy'
  n_timesteps: 28600
  learning_starts: 50
  batch_size: 64
  buffer_size: 100000
  train_freq: 1
  gradient_steps: 1
  gamma: 0.99
  learning_rate: 0.001
# level 2 (set level: 2 above and add skill_steps: 7 under it; n_timesteps stays 28600):
#  learning_starts: 50
#  batch_size: 64
#  buffer_size: 100000
#  train_freq: 1
#  gradient_steps: 1
#  gamma: 0.99
#  learning_rate: 0.001
