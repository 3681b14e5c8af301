"""gcg-nav's agent: GCG (Kahn et al., ICRA 2018) as a Stable-Baselines3 algorithm.

from gcg_agent import GCG
model = GCG("CnnPolicy", env, preset="collision")
model.learn(50_000)
"""

from __future__ import annotations

from gcg_agent.buffers import SequenceReplayBuffer, SequenceSamples
from gcg_agent.gcg import GCG, PRESETS, PiecewiseSchedule
from gcg_agent.planners import CEM, RandomShooting
from gcg_agent.policies import CnnPolicy, GCGModel, GCGPolicy, MlpPolicy

__all__ = [
    "CEM",
    "GCG",
    "PRESETS",
    "CnnPolicy",
    "GCGModel",
    "GCGPolicy",
    "MlpPolicy",
    "PiecewiseSchedule",
    "RandomShooting",
    "SequenceReplayBuffer",
    "SequenceSamples",
]
