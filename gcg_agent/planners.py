"""Model-predictive planners over action sequences: random shooting and the cross-entropy method.

A planner proposes action sequences, asks a score function how good each is and returns the best
sequence per observation; the agent executes its first action and replans at the next step (MPC).
Actions live in the model's action format: Box actions normalised to [-1, 1] (SB3's scaled
actions), Discrete actions as float indices, shape (..., H, 1).

One interface: ``plan(score, batch, generator, device, warm_start=None, shared=False) -> (best,
state)`` where ``score`` maps candidate sequences (batch, K, H, A) to scores (batch, K), higher is
better. ``shared=True`` draws the random numbers of one row and uses them for every row, so that
each row's plan is the one it would get alone (deterministic planning of a batch).
"""

from __future__ import annotations

import inspect
from abc import ABC, abstractmethod
from collections.abc import Callable

import torch as th
from gymnasium import spaces

from gcg_agent.checks import checked_int

__all__ = ["CEM", "PLANNERS", "Planner", "RandomShooting", "make_planner"]

ScoreFn = Callable[[th.Tensor], th.Tensor]


class Planner(ABC):
    """Samples action sequences of one action space.

    :param action_space: ``Box`` (sampled in [-1, 1]) or ``Discrete``.
    :param horizon: H, the sequence length.
    :param num_samples: K, sequences scored per observation (and per CEM iteration).
    """

    def __init__(self, action_space: spaces.Space, horizon: int, num_samples: int) -> None:
        if horizon < 1 or num_samples < 1:
            raise ValueError(f"horizon = {horizon} and num_samples = {num_samples} must be >= 1")
        if isinstance(action_space, spaces.Discrete):
            self.n_actions: int | None = int(action_space.n)
            self.action_dim = 1
        elif isinstance(action_space, spaces.Box):
            self.n_actions = None
            self.action_dim = int(action_space.shape[0])
        else:
            raise ValueError(f"planning needs a Box or Discrete action space, got {action_space}")
        self.horizon, self.num_samples = horizon, num_samples

    @property
    def discrete(self) -> bool:
        return self.n_actions is not None

    def uniform(
        self, shape: tuple[int, ...], generator: th.Generator, device: th.device, hold: int = 1
    ) -> th.Tensor:
        """Uniform sequences of ``shape + (H, A)`` in the model's action format.

        :param hold: steps each sampled action is held: the sequence is ``ceil(H / hold)``
            uniform actions, each repeated ``hold`` times (1: every step independent).
        """
        full = (*shape, -(-self.horizon // hold), self.action_dim)
        if self.n_actions is not None:
            draws = th.randint(0, self.n_actions, full, generator=generator, device=device).float()
        else:
            draws = th.rand(full, generator=generator, device=device) * 2.0 - 1.0
        if hold == 1:
            return draws
        return draws.repeat_interleave(hold, dim=-2)[..., : self.horizon, :]

    @abstractmethod
    def plan(
        self,
        score: ScoreFn,
        batch: int,
        generator: th.Generator,
        device: th.device,
        warm_start: th.Tensor | None = None,
        shared: bool = False,
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """Best sequence per observation, shape (batch, H, A), and the planner's next state.

        :param shared: use the same random draws for every row (each row's plan then equals its
            plan as a batch of one with the same generator state).
        """


class RandomShooting(Planner):
    """Score K uniformly sampled sequences and keep the best (the GCG paper's planner).

    :param hold: steps each sampled action is held (1, the paper: every step independent;
        e.g. 4: H = 16 steps as 4 piecewise-constant segments, so that sustained turns are
        among the candidates).
    """

    def __init__(
        self, action_space: spaces.Space, horizon: int, num_samples: int, hold: int = 1
    ) -> None:
        super().__init__(action_space, horizon, num_samples)
        self.hold = checked_int("hold", hold, 1, ("H", horizon))

    def plan(
        self,
        score: ScoreFn,
        batch: int,
        generator: th.Generator,
        device: th.device,
        warm_start: th.Tensor | None = None,
        shared: bool = False,
    ) -> tuple[th.Tensor, th.Tensor | None]:
        rows = 1 if shared else batch
        candidates = self.uniform((rows, self.num_samples), generator, device, self.hold)
        candidates = candidates.expand(batch, *candidates.shape[1:])
        best = score(candidates).argmax(dim=1)
        return candidates[th.arange(batch, device=device), best], None


class CEM(Planner):
    """Cross-entropy method: refit a sampling distribution to the elite sequences.

    Continuous actions use a per-step Gaussian clipped to [-1, 1]; discrete actions a per-step
    categorical distribution. The state passed between calls is the last mean sequence (B, H, A)
    (continuous) or the last per-step probabilities (B, H, n) (discrete), shifted one step on the
    next call so that planning warm-starts from the previous plan.

    :param iterations: refits per plan.
    :param elites: sequences kept to refit, at most ``num_samples``.
    :param init_std: the initial standard deviation of continuous actions.
    :param smoothing: weight of the old distribution when refitting, in [0, 1).
    """

    def __init__(
        self,
        action_space: spaces.Space,
        horizon: int,
        num_samples: int,
        iterations: int = 3,
        elites: int = 64,
        init_std: float = 0.5,
        smoothing: float = 0.1,
    ) -> None:
        super().__init__(action_space, horizon, num_samples)
        if iterations < 1 or not 1 <= elites <= num_samples:
            raise ValueError(
                f"CEM needs iterations >= 1 and 1 <= elites <= num_samples, got "
                f"iterations = {iterations}, elites = {elites}, num_samples = "
                f"{num_samples}"
            )
        if not 0.0 <= smoothing < 1.0 or init_std <= 0:
            raise ValueError(
                f"CEM needs 0 <= smoothing < 1 and init_std > 0, got smoothing = "
                f"{smoothing}, init_std = {init_std}"
            )
        self.iterations, self.elites = iterations, elites
        self.init_std, self.smoothing = init_std, smoothing

    def _shifted(self, warm_start: th.Tensor | None, batch: int, device: th.device) -> th.Tensor:
        width = self.n_actions if self.n_actions is not None else self.action_dim
        fresh = (
            th.full((batch, self.horizon, width), 1.0 / width, device=device)
            if self.discrete
            else th.zeros((batch, self.horizon, width), device=device)
        )
        if warm_start is None:
            return fresh
        if warm_start.shape != fresh.shape:
            raise ValueError(
                f"CEM warm start has shape {tuple(warm_start.shape)}, expected {tuple(fresh.shape)}"
            )
        return th.cat([warm_start[:, 1:], fresh[:, :1]], dim=1)

    def plan(
        self,
        score: ScoreFn,
        batch: int,
        generator: th.Generator,
        device: th.device,
        warm_start: th.Tensor | None = None,
        shared: bool = False,
    ) -> tuple[th.Tensor, th.Tensor | None]:
        dist = self._shifted(warm_start, batch, device)
        draws = 1 if shared else batch  # rows of random numbers
        std = th.full_like(dist, self.init_std)
        rows = th.arange(batch, device=device)[:, None]
        best_score = th.full((batch,), -th.inf, device=device)
        best = th.zeros((batch, self.horizon, self.action_dim), device=device)
        k = self.num_samples
        for _ in range(self.iterations):
            if self.n_actions is not None:
                # Inverse-CDF sampling of each step's categorical, from uniforms (draws, H, K).
                cdf = dist.cumsum(dim=-1)
                u = th.rand((draws, self.horizon, k), generator=generator, device=device)
                u = (u * cdf[..., -1:]).expand(batch, -1, -1).contiguous()
                index = th.searchsorted(cdf, u, right=True).clamp_max(self.n_actions - 1)
                candidates = index.permute(0, 2, 1)[..., None].float()
            else:
                noise = th.randn(
                    (draws, k, self.horizon, self.action_dim), generator=generator, device=device
                )
                candidates = (dist[:, None] + std[:, None] * noise).clamp(-1.0, 1.0)
            scores = score(candidates)
            top = scores.topk(self.elites, dim=1)
            elite = candidates[rows, top.indices]  # (B, elites, H, A)
            improved = top.values[:, 0] > best_score
            best = th.where(improved[:, None, None], elite[:, 0], best)
            best_score = th.maximum(best_score, top.values[:, 0])
            if self.n_actions is not None:
                counts = th.nn.functional.one_hot(elite[..., 0].long(), self.n_actions).float()
                fitted = counts.mean(dim=1)
            else:
                fitted = elite.mean(dim=1)
                std = (
                    self.smoothing * std + (1 - self.smoothing) * elite.std(dim=1, correction=0)
                ).clamp_min(1e-3)
            dist = self.smoothing * dist + (1 - self.smoothing) * fitted
        return best, dist


PLANNERS: dict[str, type[Planner]] = {"random_shooting": RandomShooting, "cem": CEM}


def make_planner(
    name: str, action_space: spaces.Space, horizon: int, num_samples: int, **kwargs: float
) -> Planner:
    """The planner called ``name`` (``"random_shooting"`` or ``"cem"``)."""
    if name not in PLANNERS:
        raise ValueError(f"planner = {name!r} is not known: must be one of {sorted(PLANNERS)}")
    fixed = ("action_space", "horizon", "num_samples")
    allowed = sorted(set(inspect.signature(PLANNERS[name]).parameters) - set(fixed))
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        raise ValueError(
            f"planner_kwargs {unknown} are not known for planner = {name!r}: allowed {allowed}"
        )
    return PLANNERS[name](action_space, horizon, num_samples, **kwargs)
