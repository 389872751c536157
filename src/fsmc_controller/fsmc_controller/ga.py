"""Real-coded genetic algorithm as MATLAB ``ga`` runs it with its defaults (Section II-B).

* creation: uniform in the bounds (``gacreationuniform``);
* fitness scaling: rank (``fitscalingrank``), expectation proportional to 1/sqrt(rank),
  scaled so the expectations add up to the number of parents needed;
* selection: stochastic uniform (``selectionstochunif``), one random start and equal steps
  along the line of expectations;
* elites: ``ceil(0.05 population)`` best individuals survive unchanged;
* crossover fraction 0.8 of the non-elite children, scattered crossover (a random binary
  mask picks each gene from one of two parents);
* mutation: uniform (``mutationuniform``) at rate 0.01: each gene of a mutation child is
  redrawn uniformly within its bounds with probability 0.01.
Every child lies within the bounds by construction. The state is a plain dataclass so a
run can be checkpointed after every generation and resumed bit for bit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from fleet_common.validation import ConfigError

PAPER_GENES = {  # name: (lower, upper), Section IV-C
    'rho_z': (1.0, 10.0), 'rho_phi': (1.0, 10.0), 'rho_theta': (1.0, 10.0), 'rho_psi': (1.0, 10.0),
    'lambda_z': (1.0, 10.0), 'lambda_phi': (1.0, 10.0), 'lambda_theta': (1.0, 10.0), 'lambda_psi': (1.0, 10.0),
    'alpha': (0.01, 0.9),
    'kp_x': (1.0, 100.0), 'kd_x': (1.0, 100.0), 'kp_y': (1.0, 100.0), 'kd_y': (1.0, 100.0),
}
PAPER_FIXED = {'k_z': 2.0, 'k_phi': 5.0, 'k_theta': 5.0, 'k_psi': 10.0}


@dataclass(frozen=True)
class GaConfig:
    population: int = 200
    generations: int = 50
    elite_fraction: float = 0.05
    crossover_fraction: float = 0.8
    mutation_rate: float = 0.01
    seed: int = 0

    def __post_init__(self) -> None:
        if self.population < 4:
            raise ConfigError(f'population: must be >= 4, got {self.population!r}')
        if self.generations < 1:
            raise ConfigError(f'generations: must be >= 1, got {self.generations!r}')
        if not 0.0 <= self.crossover_fraction <= 1.0:
            raise ConfigError(f'crossover_fraction: must be in [0, 1], got {self.crossover_fraction!r}')
        if not 0.0 <= self.mutation_rate <= 1.0:
            raise ConfigError(f'mutation_rate: must be in [0, 1], got {self.mutation_rate!r}')

    @property
    def elite_count(self) -> int:
        return math.ceil(self.elite_fraction * self.population)

    @property
    def crossover_count(self) -> int:
        return round(self.crossover_fraction * (self.population - self.elite_count))

    @property
    def mutation_count(self) -> int:
        return self.population - self.elite_count - self.crossover_count


def check_bounds(lower: np.ndarray, upper: np.ndarray) -> None:
    if lower.shape != upper.shape or np.any(~np.isfinite(lower)) or np.any(~np.isfinite(upper)):
        raise ConfigError('bounds: lower and upper must be finite and of equal length')
    bad = np.flatnonzero(lower >= upper)
    if bad.size:
        raise ConfigError(f'bounds: gene {int(bad[0])} has lower {lower[bad[0]]!r} >= upper {upper[bad[0]]!r}')


def rank_scaling(costs: np.ndarray, parents: int) -> np.ndarray:
    """Expectations 1/sqrt(rank) (rank 1 = lowest cost), summing to ``parents``."""
    order = np.argsort(costs, kind='stable')
    ranks = np.empty(costs.size)
    ranks[order] = np.arange(1, costs.size + 1)
    raw = 1.0 / np.sqrt(ranks)
    return parents * raw / raw.sum()


def stochastic_uniform_selection(expectation: np.ndarray, parents: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of ``parents`` individuals: equal steps along the cumulative expectation."""
    wheel = np.cumsum(expectation) / expectation.sum() * parents
    step = 1.0
    positions = rng.uniform(0.0, step) + step * np.arange(parents)
    return np.minimum(np.searchsorted(wheel, positions, side='right'), expectation.size - 1)


def scattered_crossover(parent_a: np.ndarray, parent_b: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    mask = rng.random(parent_a.shape) < 0.5
    return np.where(mask, parent_a, parent_b)


def uniform_mutation(parents: np.ndarray, lower: np.ndarray, upper: np.ndarray, rate: float,
                     rng: np.random.Generator) -> np.ndarray:
    mutate = rng.random(parents.shape) < rate
    fresh = rng.uniform(lower, upper, size=parents.shape)
    return np.where(mutate, fresh, parents)


@dataclass
class GaState:
    generation: int
    population: np.ndarray
    costs: np.ndarray | None
    rng_state: dict[str, Any]
    history: list[dict[str, float]] = field(default_factory=list)
    evaluations: int = 0


def initial_state(config: GaConfig, lower: np.ndarray, upper: np.ndarray) -> GaState:
    check_bounds(lower, upper)
    rng = np.random.default_rng(config.seed)
    population = rng.uniform(lower, upper, size=(config.population, lower.size))
    return GaState(0, population, None, rng.bit_generator.state)


def next_generation(state: GaState, config: GaConfig, lower: np.ndarray, upper: np.ndarray) -> GaState:
    """Children of an evaluated generation (elites, crossover children, mutation children)."""
    rng = np.random.default_rng()
    rng.bit_generator.state = state.rng_state
    costs, population = state.costs, state.population
    n_elite, n_cross, n_mut = config.elite_count, config.crossover_count, config.mutation_count
    parents_needed = 2 * n_cross + n_mut
    expectation = rank_scaling(costs, parents_needed)
    parents = stochastic_uniform_selection(expectation, parents_needed, rng)
    rng.shuffle(parents)
    elites = population[np.argsort(costs, kind='stable')[:n_elite]]
    a, b = parents[0:2 * n_cross:2], parents[1:2 * n_cross:2]
    crossed = scattered_crossover(population[a], population[b], rng)
    mutated = uniform_mutation(population[parents[2 * n_cross:]], lower, upper, config.mutation_rate, rng)
    children = np.clip(np.concatenate([elites, crossed, mutated]), lower, upper)
    return GaState(state.generation + 1, children, None, rng.bit_generator.state, list(state.history),
                   state.evaluations)


def evaluate(state: GaState, cost: Callable[[np.ndarray], np.ndarray]) -> GaState:
    costs = np.asarray(cost(state.population), dtype=float)
    if costs.shape != (state.population.shape[0],) or not np.all(np.isfinite(costs)):
        raise ValueError('cost function must return one finite cost per individual')
    state.costs = costs
    state.evaluations += costs.size
    best = int(np.argmin(costs))
    state.history.append({'generation': state.generation, 'best_cost': float(costs[best]),
                          'mean_cost': float(np.mean(costs)), 'evaluations': state.evaluations})
    return state


def best_of(state: GaState) -> tuple[np.ndarray, float]:
    best = int(np.argmin(state.costs))
    return state.population[best].copy(), float(state.costs[best])
