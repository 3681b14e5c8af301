# GCG, collision preset (Kahn et al. 2018, "our approach"): H = 16 collision probabilities,
# sigmoid cross-entropy, no bootstrap. The paper uses K = 4096 samples, 4 gradient steps per env
# step and lr 1e-4; that does not fit a 50k-step run on a 2-core CPU, so `.defaults` uses fewer
# samples and gradient steps (timings: docs/benchmarks.md).
# rl-baselines3-zoo's format: one section per env id with policy, n_timesteps (the budget in env
# steps) and the constructor arguments. `.defaults` is not an env id: it holds the values each
# section merges (`<<: *defaults`) and overrides. (The zoo cannot train GCG: it is not one of
# its algorithms.)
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
# The settings of record, behind the learning curve of record in docs/benchmarks.md
# (`gcg-bench run --algos gcg --envs GCGHallway-v0 --steps 50000`): uniformly random actions for
# the first 20000 steps, random shooting that holds each sampled action for 2 steps, and
# deterministic predictions (evaluation) with a running average of the weights over about 1000
# gradient steps; batch_size and buffer_size from `.defaults`. The one place these numbers live.
GCGHallway-v0: &record
  <<: *defaults
  n_timesteps: 50000
  num_samples: 256
  planner_kwargs: {hold: 2}
  learning_rate: 3.0e-4
  learning_starts: 20000
  average_tau: 0.001
  gradient_steps: 1
# The other envs (not tuned here): the settings of record of GCGHallway-v0, unchanged, so that the
# GCG-Nav 50k table also shows whether they transfer (docs/protocol.md).
GCGHallwayEmpty-v0: *record
GCGHallway3D-v0: *record
GCGForest3D-v0: *record
# GCGHallway-v0 with continuous speed (gcg-bench's name; not tuned): `.defaults` at 50k steps.
GCGHallway-v0-speed:
  <<: *defaults
  n_timesteps: 50000
