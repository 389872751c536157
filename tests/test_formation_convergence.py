"""The paper formation over its whole mission, offline.

The distributed lockstep run is bit-identical to the offline simulator
(test_fleet_run.py), so the full 120 s mission is checked here, in one process. The
bounds are the measured behaviour reported in the README (Section IV), with margin:
they fail if the formation degrades, not only if it explodes.
"""
import pytest

from fleet_bringup.metrics import run_metrics
from fleet_bringup.offline import simulate
from fleet_bringup.scenario import load_scenario


@pytest.fixture(scope='module')
def paper():
    scenario = load_scenario('paper_formation')
    return run_metrics(simulate(scenario), scenario)


def test_every_hold_ends_in_formation(paper):
    holds = paper['hold_end_errors']
    assert len(holds) == 6
    for hold in holds[2:]:  # from the third waypoint on, the formation is settled
        assert hold['max_leader_distance_error'] < 0.03
        assert hold['max_pair_distance_error'] < 0.03
    for hold in holds[:2]:
        assert hold['max_leader_distance_error'] < 0.10
        assert hold['max_pair_distance_error'] < 0.13


def test_reaches_R_and_d_and_relocates(paper):
    assert paper['settle_time_R'] is not None and paper['settle_time_R'] < 20.0
    assert paper['settle_time_d'] is not None and paper['settle_time_d'] < 20.0
    relocations = [r['time_to_R'] for r in paper['relocation_times'][1:]]
    assert all(t is not None and t < 20.0 for t in relocations)
    assert paper['min_pair_distance'] > 0.9  # never closer than the start (1 m)


def test_perturbation_is_rejected():
    scenario = load_scenario('paper_formation_perturbed')
    perturbed = run_metrics(simulate(scenario), scenario)
    for hold in perturbed['hold_end_errors'][2:]:
        assert hold['max_leader_distance_error'] < 0.03
    for follower in perturbed['followers'].values():
        assert not follower['diverged']
        assert follower['max_abs_error_after_perturbation']['z'] < 0.05
