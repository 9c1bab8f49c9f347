# rl-zoo3 hyper-parameters for SAC over sb3_hlsl.SkillWrapper level 1 on the continuous-control envs
# (python -m rl_zoo3.train --algo sac --env MountainCarContinuous-v0 --conf-file examples/hyperparams/sac_continuous.yml
#  --gym-packages sb3_hlsl). The values are sb3_hlsl.skill_agent_kwargs(7, "SAC") (tests/test_hyperparams.py
# checks that they agree): one agent step is a 7-step skill, so the discount is set per skill. Measured on
# MountainCarContinuous-v0 (docs/envs.md): the flag on 15 of 15 runs (5 agent seeds on each of HLSL seeds 0-2)
# within 100k primitive steps, most by 25k.
# n_timesteps counts agent steps (skills): 14,300 level-1 skills are 100k primitive steps.
# The model paths are where examples/continuous_control.py --out runs/<env> saves its HLSL model.
MountainCarContinuous-v0:
  env_wrapper:
    - sb3_hlsl.wrappers.SkillWrapper:
        model: runs/mcc/hlsl.zip
        level: 1
  policy: 'MlpPolicy'
  n_timesteps: 14300
  learning_starts: 50
  batch_size: 64
  buffer_size: 100000
  train_freq: 1
  gradient_steps: 1
  gamma: 0.99
  learning_rate: 0.001
Pendulum-v1:
  env_wrapper:
    - sb3_hlsl.wrappers.SkillWrapper:
        model: runs/pendulum/hlsl.zip
        level: 1
  policy: 'MlpPolicy'
  n_timesteps: 14300
  learning_starts: 50
  batch_size: 64
  buffer_size: 100000
  train_freq: 1
  gradient_steps: 1
  gamma: 0.99
  learning_rate: 0.001
sb3_hlsl/Hopper-v5:
  env_wrapper:
    - sb3_hlsl.wrappers.SkillWrapper:
        model: runs/hopper/hlsl.zip
        level: 1
  policy: 'MlpPolicy'
  n_timesteps: 142900
  learning_starts: 50
  batch_size: 64
  buffer_size: 100000
  train_freq: 1
  gradient_steps: 1
  gamma: 0.99
  learning_rate: 0.001
