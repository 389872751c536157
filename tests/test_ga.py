import numpy as np
import pytest

from fleet_common.validation import ConfigError
from fsmc_controller import ga

LOWER, UPPER = np.array([0.0, -1.0, 10.0]), np.array([1.0, 1.0, 20.0])


def sphere(population):
    centre = np.array([0.3, -0.2, 12.0])
    return np.sum((population - centre) ** 2, axis=1)


def test_counts_follow_matlab_defaults():
    config = ga.GaConfig(population=200)
    assert config.elite_count == 10
    assert config.crossover_count == 152
    assert config.mutation_count == 38


def test_rank_scaling_expectations():
    expectation = ga.rank_scaling(np.array([3.0, 1.0, 2.0, 10.0]), parents=8)
    assert expectation.sum() == pytest.approx(8.0)
    raw = 1 / np.sqrt([3, 1, 2, 4])
    assert np.allclose(expectation, 8 * raw / raw.sum())


def test_stochastic_uniform_selection_matches_expectation():
    rng = np.random.default_rng(0)
    expectation = np.array([4.0, 2.0, 1.0, 1.0])
    counts = np.zeros(4)
    for _ in range(2000):
        picks = ga.stochastic_uniform_selection(expectation, 8, rng)
        counts += np.bincount(picks, minlength=4)
    assert np.allclose(counts / 2000, expectation, atol=0.02)
    # low variance: each individual is picked floor(e) or ceil(e) times
    picks = ga.stochastic_uniform_selection(np.array([2.5, 2.5, 3.0]), 8, np.random.default_rng(1))
    assert set(np.bincount(picks, minlength=3)) <= {2, 3}


def test_elites_survive_and_bounds_hold():
    config = ga.GaConfig(population=40, generations=5, seed=3)
    state = ga.evaluate(ga.initial_state(config, LOWER, UPPER), sphere)
    best = state.population[np.argsort(state.costs)[:config.elite_count]]
    child = ga.next_generation(state, config, LOWER, UPPER)
    assert np.array_equal(child.population[:config.elite_count], best)
    for _ in range(20):
        state = ga.next_generation(ga.evaluate(state, sphere), config, LOWER, UPPER)
        assert np.all(state.population >= LOWER) and np.all(state.population <= UPPER)


def test_uniform_mutation_rate_statistics():
    rng = np.random.default_rng(5)
    parents = np.tile((LOWER + UPPER) / 2, (20000, 1))
    mutated = ga.uniform_mutation(parents, LOWER, UPPER, 0.01, rng)
    changed = np.mean(mutated != parents)
    assert changed == pytest.approx(0.01, abs=0.0015)
    assert np.all(mutated >= LOWER) and np.all(mutated <= UPPER)


def test_scattered_crossover_takes_each_gene_from_a_parent():
    rng = np.random.default_rng(2)
    a, b = np.zeros((1000, 3)), np.ones((1000, 3))
    child = ga.scattered_crossover(a, b, rng)
    assert set(np.unique(child)) == {0.0, 1.0}
    assert np.mean(child) == pytest.approx(0.5, abs=0.03)


def run(seed, generations, start=None):
    config = ga.GaConfig(population=30, generations=generations, seed=seed)
    state = start or ga.initial_state(config, LOWER, UPPER)
    while True:
        if state.costs is None:
            state = ga.evaluate(state, sphere)
        if len(state.history) >= generations:
            return state
        state = ga.next_generation(state, config, LOWER, UPPER)


def test_reproducible_with_a_seed_and_improves():
    first, again = run(7, 15), run(7, 15)
    assert np.array_equal(first.population, again.population)
    assert first.history[-1]['best_cost'] < first.history[0]['best_cost']
    assert first.history[-1]['best_cost'] < 0.05
    assert not np.array_equal(run(8, 15).population, first.population)


def test_bad_bounds_are_refused():
    with pytest.raises(ConfigError, match='gene 1'):
        ga.check_bounds(np.array([0.0, 2.0]), np.array([1.0, 1.0]))
