"""The shipped formation scenarios over their whole mission, offline.

The distributed lockstep run is bit-identical to the offline simulator
(test_fleet_run.py), so the full 120 s missions are checked here, in one process,
against the formation targets of docs/formation-control.md: every relocation inside the
5 cm band within 10 s of the leader's step, at most 2 zero crossings of r - R per
follower per hold, no pair closer than the start (1 m), end-of-hold errors at most 2 cm.
"""
import pytest

from fleet_bringup.analysis import formation_study
from fleet_bringup.analysis.metrics import run_metrics
from fleet_bringup.scenario import load_scenario
from fleet_bringup.sim.offline import simulate


@pytest.fixture(scope='module', params=['paper_formation', 'paper_formation_perturbed', 'formation_6'])
def flown(request):
    scenario = load_scenario(request.param)
    return scenario, run_metrics(simulate(scenario), scenario)


def test_every_relocation_settles_without_ringing(flown):
    scenario, metrics = flown
    holds = metrics['holds']
    assert [h['start'] for h in holds] == [0.0] + scenario.mission.step_times()
    for hold in holds[1:]:
        assert hold['settle_time'] is not None and hold['settle_time'] <= 10.0, hold
        assert max(hold['crossings'].values()) <= 2, hold
        assert hold['end_leader_distance_error'] <= 0.02, hold
        assert hold['end_pair_distance_error'] <= 0.02, hold
    assert holds[0]['settle_time'] is not None and holds[0]['settle_time'] < 10.0  # assembly from the ground
    assert metrics['min_pair_distance'] >= 1.0 - 1e-9
    assert formation_study.summarise(metrics)['meets_targets']


def test_perturbation_is_rejected():
    scenario = load_scenario('paper_formation_perturbed')
    perturbed = run_metrics(simulate(scenario), scenario)
    for follower in perturbed['followers'].values():
        assert not follower['diverged']
        assert follower['max_abs_error_after_perturbation']['z'] < 0.05
