# GCG, nstep_double_q preset (the paper's 5-step double Q-learning): N = 5 value outputs, MSE
# to an N-step double-Q target scored by a target network. Same budget-fitting settings as gcg.yml
# (K = 256 samples, 1 gradient step per env step, lr 3e-4) so the presets differ only in the graph.
# rl-baselines3-zoo's format: one section per env id with policy, n_timesteps (the budget in env
# steps) and the constructor arguments. `.defaults` is not an env id: it holds the values each
# section merges (`<<: *defaults`) and overrides. (The zoo cannot train GCG.)
# Runner keys: policy, n_envs, n_timesteps. Every other key is a GCG constructor argument.
.defaults: &defaults
  policy: CnnPolicy
  n_envs: 1
  num_samples: 256
  learning_rate: 3.0e-4
  batch_size: 32
  gradient_steps: 1
  learning_starts: 1000
  buffer_size: 100000
# Discrete actions explore like dqn.yml at a 50k budget: epsilon 1 -> 0.01 over the first 10k
# steps (GCG's own default is 1 -> 0.1 -> 0.01 at 0, 25k, 50k). On GCGHallwayDiscrete-v0 the
# settings of record of GCGHallway-v0 were chosen over `.defaults` on seeds 1000-1001
# (docs/benchmarks.md, "Hyperparameters of the comparison"): 20000 uniformly random steps (so
# epsilon is 0.01 once planning starts), each sampled action held 2 steps, weight average tau 0.001.
GCGHallwayDiscrete-v0:
  <<: *defaults
  n_timesteps: 50000
  exploration_schedule: [[0, 1.0], [10000, 0.01]]
  learning_starts: 20000
  planner_kwargs: {hold: 2}
  average_tau: 0.001
# highway-fast-v0 (not tuned here): explores as dqn.yml's highway section (highway-env's own
# SB3 DQN settings) does at the comparison's 15k steps: from step 200, epsilon 1 -> 0.05 over
# the first 10500 steps (70%).
highway-fast-v0:
  <<: *defaults
  n_timesteps: 15000
  learning_starts: 200
  exploration_schedule: [[0, 1.0], [10500, 0.05]]
# The other envs (not tuned here): `.defaults` at the 50k-step budget.
GCGHallway-v0: &hallway
  <<: *defaults
  n_timesteps: 50000
GCGHallwayEmpty-v0: *hallway
GCGHallway-v0-speed:
  <<: *defaults
  n_timesteps: 50000
GCGHallway3D-v0:
  <<: *defaults
  n_timesteps: 50000
GCGForest3D-v0:
  <<: *defaults
  n_timesteps: 50000
