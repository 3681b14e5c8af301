# SB3 PPO on images, rl-baselines3-zoo's Atari settings: 8 envs x 128 steps per update,
# 4 epochs of batch 256, lr 2.5e-4, clip 0.1, entropy 0.01, value coefficient 0.5.
# Runner keys: policy, n_envs. Every other key is a PPO constructor argument.
default:
  policy: CnnPolicy
  n_envs: 8
  n_steps: 128
  n_epochs: 4
  batch_size: 256
  learning_rate: 2.5e-4
  clip_range: 0.1
  ent_coef: 0.01
  vf_coef: 0.5
GCGHallwayDiscrete-v0: {}
GCGHallway-v0: {}
highway-fast-v0: {}
