"""fleet_bringup.bench.realtime_check: each realtime run judged against the lockstep run."""
import json

import numpy as np
import pytest

from fleet_bringup.analysis.metrics import run_metrics
from fleet_bringup.bench.realtime_check import judge, lowest_after_take_off
from fleet_bringup.scenario import load_scenario
from fleet_bringup.sim.offline import simulate


def test_the_lowest_height_counts_from_take_off_and_skips_missing_samples():
    assert lowest_after_take_off(np.array([0.0, 0.2, 0.6, np.nan, 1.4, 0.9])) == 0.6
    assert lowest_after_take_off(np.array([0.0, 0.7, 0.3, 1.0])) == 0.3  # fell after take-off
    assert lowest_after_take_off(np.array([0.0, 0.1, np.nan])) is None  # never took off


def written_run(tmp_path, scenario, failure=None):
    record = simulate(scenario)
    metrics = run_metrics(record, scenario)
    metrics['run'] = {'failure': failure, 'loop_timing': {}}
    tmp_path.mkdir(parents=True, exist_ok=True)
    (tmp_path / 'metrics.json').write_text(json.dumps(metrics))
    record.save(tmp_path / 'trajectory.npz')
    return record, metrics


def test_a_run_equal_to_lockstep_passes_and_each_shortfall_is_named(tmp_path):
    scenario = load_scenario('paper_formation', duration=6.0)
    ticks = scenario.clock.ticks_for(scenario.duration)
    record, lockstep = written_run(tmp_path / 'same', scenario)
    verdict = judge(tmp_path / 'same', 0, lockstep, ticks)
    assert verdict['passed'], verdict['problems']
    assert set(verdict['recorded_share'].values()) == {1.0}
    # lockstep 10 times more accurate than this run: both errors beyond 3 times
    tighter = {key: lockstep[key] / 10 for key in ('max_final_leader_distance_error', 'max_final_pair_distance_error')}
    verdict = judge(tmp_path / 'same', 0, tighter, ticks)
    assert not verdict['passed'] and not verdict['strict']
    assert [p.split()[0] for p in verdict['problems']] == list(tighter)
    assert verdict['max_final_pair_distance_error_vs_lockstep'] == pytest.approx(10.0)
    # both at the level of rounding (lockstep 1e-10 m, realtime 1e-8 m): passes, but not strictly
    at_rounding = dict(lockstep, max_final_leader_distance_error=5e-7, max_final_pair_distance_error=1e-8)
    (tmp_path / 'same' / 'metrics.json').write_text(json.dumps(at_rounding))
    rounding = {'max_final_leader_distance_error': 5e-7, 'max_final_pair_distance_error': 1e-10}
    verdict = judge(tmp_path / 'same', 0, rounding, ticks)
    assert verdict['passed'] and not verdict['strict'], verdict['problems']
    assert verdict['max_final_pair_distance_error_vs_lockstep'] == pytest.approx(100.0)
    assert judge(tmp_path / 'same', 0, at_rounding, ticks)['strict']
    # a failed run, a vehicle below 0.5 m after take-off, a record missing ticks
    record.vehicles['uav2'].state[-10:, 2] = 0.3
    record.vehicles['uav3'].time[: ticks // 10] = np.nan
    record.save(tmp_path / 'same' / 'trajectory.npz')
    verdict = judge(tmp_path / 'same', 1, lockstep, ticks)
    problems = '\n'.join(verdict['problems'])
    assert 'exit 1' in problems and 'uav2: lowest after take-off 0.3' in problems
    assert 'uav3: 90.0% of its ticks recorded' in problems


def test_a_run_without_metrics_fails(tmp_path):
    verdict = judge(tmp_path, -9, {}, 100)
    assert verdict['problems'] == ['no metrics.json (exit -9)'] and not verdict['passed']


def test_the_check_writes_its_lockstep_reference_and_refuses_a_negative_count(tmp_path, capsys):
    """No runs asked (the runs themselves are `make realtime-check`'s): the lockstep figures
    it judges against are written, and a bad count is refused naming the option."""
    import pytest

    from fleet_bringup.bench.realtime_check import main
    assert main(['paper_formation', '--duration', '2', '--idle', '0', '--busy', '0', '--out', str(tmp_path)]) == 0
    summary = json.loads((tmp_path / 'results.json').read_text())
    assert summary['runs'] == [] and summary['passed'] == 0 and summary['duration'] == 2.0
    assert summary['lockstep']['max_final_leader_distance_error'] > 0.0
    with pytest.raises(SystemExit):
        main(['--busy', '-1', '--out', str(tmp_path)])
    assert '--busy: must be >= 0, got -1' in capsys.readouterr().err
