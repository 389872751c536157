"""`fleet tune` and the batch evaluator (short scenarios, small populations)."""
import csv
from pathlib import Path

import numpy as np
import pytest
import yaml

from fleet_bringup.analysis.metrics import formation_cost, run_metrics
from fleet_bringup.scenario import load_scenario
from fleet_bringup.sim.offline import simulate
from fleet_bringup.tune import tuning
from fleet_bringup.tune.tuning import DIVERGED_COST, candidate_costs
from fleet_common.validation import ConfigError
from helpers import fleet

SCENARIOS = Path(__file__).resolve().parents[1] / 'src' / 'fleet_bringup' / 'fleet_bringup' / 'scenarios'


def test_batch_costs_equal_single_runs():
    scenario = load_scenario('paper_single', duration=12.0)
    names = ['alpha', 'lambda_z', 'kp_x']
    # includes an oscillating candidate (alpha 0.8, lambda_z 9, kp_x 20), which amplifies
    # any difference in rounding: the batch must fly exactly what a single run flies
    population = np.array([[0.5, 7.0, 30.0], [0.2, 3.0, 50.0], [0.3, 5.0, 40.0], [0.8, 9.0, 20.0]])
    batch = candidate_costs(scenario, names, population)
    for row, cost in zip(population, batch):
        single = load_scenario('paper_single', 12.0, overrides={
            'controller.fsmc.alpha': row[0], 'controller.fsmc.lambda_z': row[1], 'controller.pd.kp_x': row[2]})
        result = run_metrics(simulate(single), single)
        if result['diverged']:  # the GA parks what the metrics call diverged
            assert cost == DIVERGED_COST
            continue
        # same trajectory; only the order of the IAE summation differs (metrics sums an array)
        assert abs(cost - result['iae']) <= 1e-12 * cost
    assert np.sum(batch < DIVERGED_COST) >= 3


def test_diverging_candidate_gets_a_finite_penalty(tmp_path):
    """A constant 2 m/s^2 push along x from t = 2 s: the candidate without an x loop
    (kp_x = kd_x = 0) drifts as x = (t - 2)^2 and leaves the track (10 m) at t = 5.2 s on
    any CPU, by physics, not by rounding; the Table 1 loop holds it within centimetres.
    At 0.5 ms both loops are far inside the sampled boundary-layer bound h k / eps < 2."""
    spec = yaml.safe_load((SCENARIOS / 'paper_single.yaml').read_text())
    spec['sample_time'] = 0.0005
    spec['vehicles'][0]['perturbation'] = {'x': {'offset': 2.0, 'amplitude': 0.0, 'period': 1.0, 'start': 2.0}}
    (tmp_path / 'pushed.yaml').write_text(yaml.safe_dump(spec))
    costs = candidate_costs(load_scenario(str(tmp_path / 'pushed.yaml'), duration=10.0), ['kp_x', 'kd_x'],
                            np.array([[0.0, 0.0], [30.0, 5.0]]))
    assert costs[0] == DIVERGED_COST
    assert np.isfinite(costs[1]) and costs[1] < 1.0
    # the same candidate at 5 s (3 s of drift, 9 m): off, but not yet gone
    early = candidate_costs(load_scenario(str(tmp_path / 'pushed.yaml'), duration=5.0), ['kp_x', 'kd_x'],
                            np.array([[0.0, 0.0]]))
    assert 5.0 < early[0] < 20.0


def tune_args(out, extra=()):
    return ['tune', 'paper_single', '--duration', '3', '--population', '8', '--generations', '3', '--seed', '4',
            '--workers', '2', '--out', out, '--quiet', *extra]


def test_tune_writes_outputs_and_resume_equals_uninterrupted(tmp_path, ros_env, processes):
    code, out = fleet(tune_args(tmp_path / 'full'), ros_env, processes)
    assert code == 0, out
    best = yaml.safe_load((tmp_path / 'full' / 'best_params.yaml').read_text())
    assert set(best['controller']['fsmc']) >= {'alpha', 'rho_z', 'lambda_psi', 'k_z'}
    assert best['controller']['fsmc']['k_z'] == 2.0
    assert 1.0 <= best['controller']['pd']['kp_x'] <= 100.0
    rows = list(csv.DictReader(open(tmp_path / 'full' / 'history.csv')))
    assert len(rows) == 3 and float(rows[-1]['best_cost']) <= float(rows[0]['best_cost'])
    assert (tmp_path / 'full' / 'convergence.png').exists()
    # interrupted after 2 generations, then resumed to 3
    code, out = fleet(['tune', 'paper_single', '--duration', '3', '--population', '8', '--generations', '2',
                       '--seed', '4', '--workers', '1', '--out', tmp_path / 'part', '--quiet'], ros_env, processes)
    assert code == 0, out
    code, out = fleet(tune_args(tmp_path / 'resumed', ['--resume', tmp_path / 'part']), ros_env, processes)
    assert code == 0, out
    resumed = yaml.safe_load((tmp_path / 'resumed' / 'best_params.yaml').read_text())
    assert resumed['controller'] == best['controller']
    assert list(csv.DictReader(open(tmp_path / 'resumed' / 'history.csv'))) == rows
    # the tuned gains fly
    code, out = fleet(['sim', 'paper_single', '--duration', '3', '--params', tmp_path / 'full' / 'best_params.yaml',
                       '--out', tmp_path / 'fly', '--quiet'], ros_env, processes)
    assert code == 0, out


def test_differential_evolution_with_the_same_budget(tmp_path, ros_env, processes):
    code, out = fleet(tune_args(tmp_path, ['--optimizer', 'de']), ros_env, processes)
    assert code == 0, out
    rows = list(csv.DictReader(open(tmp_path / 'history.csv')))
    assert int(rows[-1]['evaluations']) <= 8 * 3 + 13
    assert yaml.safe_load((tmp_path / 'best_params.yaml').read_text())['meta']['optimizer'] == 'de'


def test_shipped_paper_ga_result_reproduces_its_cost():
    """The paper's GA configuration (200 x 50) was run once; its gains fly to the IAE it found."""
    import fleet_bringup
    params = Path(fleet_bringup.__file__).parent / 'params' / 'paper_single_ga_200x50.yaml'
    meta = yaml.safe_load(params.read_text())['meta']
    assert meta['population'] == 200 and meta['generations'] == 50 and meta['evaluations'] == 10_000
    # tuned at h = 1 ms (meta), before paper_single moved to 0.5 ms
    scenario = load_scenario('paper_single', params_file=params, overrides={'sample_time': meta['sample_time']})
    iae = run_metrics(simulate(scenario), scenario)['iae']
    assert abs(iae - meta['best_iae']) <= 1e-12 * iae
    table1 = load_scenario('paper_single', overrides={'controller.fsmc.alpha': 0.1, 'sample_time': meta['sample_time']})
    assert iae < run_metrics(simulate(table1), table1)['iae'] / 10  # far better than Table 1's best


def test_tune_a_formation_scenario_tunes_its_field(tmp_path, ros_env, processes):
    code, out = fleet(['tune', 'paper_formation', '--duration', '25', '--population', '4', '--generations', '2',
                       '--out', tmp_path, '--quiet'], ros_env, processes)
    assert code == 0, out
    document = yaml.safe_load((tmp_path / 'best_params.yaml').read_text())
    assert set(document['formation']) == set(tuning.FORMATION_GENES) and 'controller' not in document
    for name, (lower, upper) in tuning.FORMATION_GENES.items():
        assert lower <= document['formation'][name] <= upper
    scenario = load_scenario('paper_formation', duration=25.0, params_file=tmp_path / 'best_params.yaml')
    cost = formation_cost(run_metrics(simulate(scenario), scenario))
    assert abs(cost - document['meta']['best_formation_cost']) <= 1e-12 * cost  # the cost it reported


def test_formation_genes_need_a_formation(tmp_path):
    spec = tmp_path / 'tuning.yaml'
    spec.write_text('genes: {k_a: [1, 5]}\n')
    with pytest.raises(ConfigError, match='formation numbers need a scenario with followers'):
        tuning.load_tuning(str(spec), load_scenario('paper_single'))


@pytest.mark.parametrize('scenario, params_name, before', [
    ('paper_formation', 'paper_formation_field_ga_20x10.yaml', {}),  # the hand-tuned field it ships
    ('paper_formation_as_written', 'paper_formation_as_written_ga_20x10.yaml',  # a sweep's best, before the GA
     {'formation.k_a': 2.0, 'formation.k_r': 4.0, 'formation.damping': 2.8, 'formation.max_speed': 1.5}),
])
def test_shipped_formation_ga_result_reproduces_its_cost(scenario, params_name, before):
    """`fleet tune SCENARIO` (20 x 10) was run once; its field flies to the cost it found,
    below that of the field it started from."""
    import fleet_bringup
    params = Path(fleet_bringup.__file__).parent / 'params' / params_name
    meta = yaml.safe_load(params.read_text())['meta']
    assert meta['population'] == 20 and meta['generations'] == 10 and meta['evaluations'] == 200
    tuned = load_scenario(scenario, params_file=params)
    cost = formation_cost(run_metrics(simulate(tuned), tuned))
    assert abs(cost - meta['best_formation_cost']) <= 1e-12 * cost
    hand = load_scenario(scenario, overrides=before)
    assert cost < formation_cost(run_metrics(simulate(hand), hand))
