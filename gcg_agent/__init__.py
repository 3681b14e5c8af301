"""gcg-nav's agent: GCG (Kahn et al., ICRA 2018) as a Stable-Baselines3 algorithm.

The modules follow the paper: :mod:`~gcg_agent.model` (encoder -> recurrent core -> heads, and
the bootstrap ensemble), :mod:`~gcg_agent.objective` (how plans are scored),
:mod:`~gcg_agent.planners`, :mod:`~gcg_agent.buffers`, :mod:`~gcg_agent.losses`,
:mod:`~gcg_agent.policies` and the algorithm, :mod:`~gcg_agent.gcg`.

from gcg_agent import GCG
model = GCG("CnnPolicy", env, preset="collision")
model.learn(50_000)
"""

from __future__ import annotations

try:
    import stable_baselines3  # noqa: F401
    import torch  # noqa: F401
except ImportError as error:  # pragma: no cover - depends on the installation
    raise ImportError(
        f"gcg_agent needs torch and stable-baselines3 ({error}); install them with "
        "pip install torch==2.13.0 'gcg-nav[agent]' (any torch >= 2.3 works)"
    ) from error

from gcg_agent.buffers import SequenceReplayBuffer, SequenceSamples
from gcg_agent.exploration import PiecewiseSchedule
from gcg_agent.gcg import GCG, PRESETS
from gcg_agent.model import GCGModel, GCGNetwork
from gcg_agent.objective import Objective, SpeedCost
from gcg_agent.planners import CEM, RandomShooting
from gcg_agent.policies import CnnPolicy, GCGPolicy, MlpPolicy, MultiInputPolicy

__all__ = [
    "CEM",
    "GCG",
    "PRESETS",
    "CnnPolicy",
    "GCGModel",
    "GCGNetwork",
    "GCGPolicy",
    "MlpPolicy",
    "MultiInputPolicy",
    "Objective",
    "PiecewiseSchedule",
    "RandomShooting",
    "SequenceReplayBuffer",
    "SequenceSamples",
    "SpeedCost",
]
