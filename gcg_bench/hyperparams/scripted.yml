# The scripted reference line (gcg_bench/reference.py, docs/protocol.md): ReferenceAgent with
# ScriptedPolicy learns nothing; gcg-bench drives it for the budget and evaluates it as any algorithm.
# rl-baselines3-zoo's format (one section per env id with policy and n_timesteps); the zoo
# cannot train it (not one of its algorithms).
.defaults: &defaults
  policy: ScriptedPolicy
  n_envs: 1
  n_timesteps: 50000
GCGHallwayDiscrete-v0: *defaults
GCGHallway-v0: *defaults
GCGHallwayEmpty-v0: *defaults
GCGHallway-v0-speed: *defaults
GCGHallway3D-v0: *defaults
GCGForest3D-v0: *defaults
highway-fast-v0:
  <<: *defaults
  n_timesteps: 15000
