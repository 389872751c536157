"""The offline simulator through the ``fleet`` CLI (no ROS involved)."""
import csv
import json

import numpy as np
import pytest

from fleet_bringup.scenario import load_scenario
from fleet_bringup.sim.offline import simulate
from helpers import fleet, metrics

SINGLE_KEYS = ('iae', 'iae_x', 'iae_y', 'iae_z', 'rise_time_z', 'settling_time_z', 'overshoot_z',
               'max_abs_error_after_perturbation', 'control_effort', 'sample_time', 'wall_time_s')


def test_fleet_help(ros_env, processes):
    code, out = fleet(['--help'], ros_env, processes)
    assert code == 0
    for command in ('sim', 'run', 'scenarios'):
        assert command in out


def test_paper_single_through_the_perturbation(tmp_path, ros_env, processes):
    code, out = fleet(['sim', 'paper_single', '--duration', '26', '--out', tmp_path, '--quiet'], ros_env, processes)
    assert code == 0, out
    result = metrics(tmp_path)
    for key in SINGLE_KEYS:
        assert result[key] is not None, key
    assert not result['diverged'] and result['sample_time'] == 0.0005
    assert result['max_abs_error_after_perturbation']['z'] < 0.01
    assert 0.5 < result['rise_time_z'] < 2.0
    for name in ('fig4_references', 'fig5_tracking', 'fig6_errors', 'fig7_control'):
        assert (tmp_path / 'figures' / 'uav0' / f'{name}.png').stat().st_size > 10_000


def test_alpha_sweep_writes_table_and_overlays(tmp_path, ros_env, processes):
    code, out = fleet(['sim', 'paper_single', '--duration', '3', '--sweep', 'alpha=0.3,0.7', '--out', tmp_path],
                      ros_env, processes)
    assert code == 0, out
    rows = json.loads((tmp_path / 'sweep.json').read_text())
    assert [row['alpha'] for row in rows] == [0.3, 0.7]
    assert rows[0]['iae'] != rows[1]['iae']  # each row flew its own alpha
    with open(tmp_path / 'sweep.csv') as handle:
        assert len(list(csv.DictReader(handle))) == 2
    assert (tmp_path / 'figures' / 'fig5_tracking.png').exists()
    assert (tmp_path / 'alpha_0.3' / 'metrics.json').exists()


def test_bad_scenario_exits_2_naming_the_key(tmp_path, ros_env, processes):
    bad = tmp_path / 'bad.yaml'
    bad.write_text((load_scenario.__globals__['resolve_scenario_path']('paper_single')).read_text()
                   .replace('mass: 1.4', 'mass: -1.4'))
    code, out = fleet(['sim', bad, '--out', tmp_path / 'out'], ros_env, processes)
    assert code == 2
    assert 'vehicle_model.mass' in out and '-1.4' in out
    assert not (tmp_path / 'out').exists()


def test_batched_fleet_equals_each_vehicle_alone():
    scenario = load_scenario('paper_formation', duration=1.0)
    together = simulate(scenario)
    from fleet_bringup.scenario import parse_scenario
    spec = scenario.to_dict()
    spec['vehicles'] = [v for v in spec['vehicles'] if v['role'] == 'leader']
    spec.pop('formation')
    alone = simulate(parse_scenario(spec))
    assert np.array_equal(together.leader.state, alone.leader.state)


@pytest.mark.parametrize('name', ['paper_formation', 'formation_6'])
def test_formation_metrics_keys(name):
    from fleet_bringup.analysis.metrics import run_metrics
    scenario = load_scenario(name, duration=2.0)
    result = run_metrics(simulate(scenario), scenario)
    for key in ('max_final_leader_distance_error', 'max_final_pair_distance_error', 'holds',
                'min_pair_distance', 'iae', 'wall_time_s',
                'realtime_factor', 'followers', 'pairs'):
        assert key in result
    assert len(result['followers']) == len(scenario.followers)


def test_shipped_single_vehicle_inputs_are_smooth():
    """Fig. 7's smooth inputs: the shipped sample time keeps h k / eps below the sampled
    boundary layer's bound 2 on every axis, and the control effort is within 1.5 times
    that of a 0.25 ms run (at 1 ms, h k / eps = 2 and u1 chatters: 30 times the effort)."""
    from fleet_bringup.analysis.metrics import run_metrics
    shipped = load_scenario('paper_single')
    gains = shipped.controller.fsmc
    for k in (gains.k_z, gains.k_phi, gains.k_theta, gains.k_psi):
        assert shipped.sample_time * k / gains.eps < 2.0
    fine = load_scenario('paper_single', overrides={'sample_time': 0.00025})
    coarse = load_scenario('paper_single', overrides={'sample_time': 0.001})
    effort = {name: run_metrics(simulate(s), s)['control_effort']['total']
              for name, s in (('shipped', shipped), ('fine', fine), ('coarse', coarse))}
    assert effort['shipped'] <= 1.5 * effort['fine']
    assert effort['coarse'] > 10 * effort['fine']  # the chatter this sample time avoids
