"""A vehicle pushed towards another in the shipped paper_formation: the neighbours'
references react to where it really is (the repulsion on measured positions, Eq. 67),
the closest approach beats the run in which nobody reacts, nothing diverges and the
formation is back in its band.

The push is a 1 s, 9.7 m/s^2 horizontal perturbation (two constant terms of Eq. 46)
during the hold of paper_formation that starts at t = 40 s."""
import numpy as np
import pytest
import yaml

from fleet_bringup.analysis.metrics import run_metrics
from fleet_bringup.scenario import parse_scenario, resolve_scenario_path
from fleet_bringup.sim.offline import simulate
from helpers import assert_equals_offline, fleet

PUSH = 9.7  # m/s^2
HOLD = (40.0, 60.0)  # the leader's third waypoint
PUSH_START, PUSH_END = 44.0, 45.0
BACK_IN_BAND = 10.0  # s after the push ends
NOT_DIVERGED = 5.0  # m: no vehicle farther than this from where the unpushed run has it


def spec_of(duration: float = HOLD[1], scenario: str = 'paper_formation', **formation) -> dict:
    spec = yaml.safe_load(resolve_scenario_path(scenario).read_text())
    spec['duration'] = duration
    spec['formation'].update(formation)
    return spec


def push_terms(direction: np.ndarray, start: float = PUSH_START, end: float = PUSH_END) -> dict:
    """nu on x and y: PUSH along ``direction`` from ``start`` to ``end`` (an offset and
    its negative, Eq. 46)."""
    unit = direction[:2] / np.linalg.norm(direction[:2])
    return {axis: [{'offset': float(PUSH * c), 'start': start}, {'offset': float(-PUSH * c), 'start': end}]
            for axis, c in zip('xy', unit)}


def pushed(spec: dict, pushes: dict[str, dict]) -> dict:
    spec = yaml.safe_load(yaml.safe_dump(spec))
    for vehicle in spec['vehicles']:
        if vehicle['name'] in pushes:
            vehicle['perturbation'] = pushes[vehicle['name']]
    return spec


def fly(spec: dict):
    scenario = parse_scenario(spec)
    return scenario, simulate(scenario)


@pytest.fixture(scope='module')
def calm():
    """The shipped run without a push, and each vehicle's position when the push starts."""
    scenario, record = fly(spec_of())
    at = int(round(PUSH_START / scenario.clock.sample_time))
    return record, {name: v.state[at, :3] for name, v in record.vehicles.items()}


def window(record) -> np.ndarray:
    time = record.leader.time
    return (time >= PUSH_START) & (time < HOLD[1])


def closest(record, a: str, others, against=None) -> float:
    """The closest ``a`` (of ``record``) came to any of ``others`` (of ``against``) in the window."""
    against = against or record
    inside = window(record)
    ours = record.vehicles[a].state[inside, :3]
    return min(float(np.min(np.linalg.norm(ours - against.vehicles[o].state[inside, :3], axis=1))) for o in others)


def reference_moved(record, calm_record, name: str) -> float:
    inside = window(record)
    return float(np.max(np.linalg.norm(record.vehicles[name].reference[inside, :3]
                                       - calm_record.vehicles[name].reference[inside, :3], axis=1)))


def assert_not_diverged(record, calm_record) -> None:
    inside = window(record)
    for name, vehicle in record.vehicles.items():
        off = np.linalg.norm(vehicle.state[inside, :3] - calm_record.vehicles[name].state[inside, :3], axis=1)
        assert np.all(np.isfinite(off)) and off.max() < NOT_DIVERGED, (name, off.max())


def assert_recovered(scenario, record, calm_record) -> None:
    assert_not_diverged(record, calm_record)
    hold = next(h for h in run_metrics(record, scenario)['holds'] if h['start'] == HOLD[0])
    assert hold['settle_time'] is not None and hold['settle_time'] <= PUSH_END + BACK_IN_BAND - HOLD[0], hold


def toward(where: dict, a: str, b: str) -> dict:
    """The push on ``a`` towards ``b``'s position at the push's start."""
    return push_terms(where[b] - where[a])


@pytest.fixture(scope='module')
def blind():
    """The same field without the measured repulsion (the control): its spec and its run
    without a push."""
    spec = spec_of(measured_repulsion=0.0)
    _, calm_record = fly(spec)
    return spec, calm_record


def test_a_follower_pushed_towards_a_neighbour_moves_the_neighbours_references_away(calm):
    calm_record, where = calm
    scenario, record = fly(pushed(spec_of(), {'uav3': toward(where, 'uav3', 'uav1')}))
    for neighbour in ('uav1', 'uav2'):
        assert reference_moved(record, calm_record, neighbour) >= 0.1, neighbour
    actual = closest(record, 'uav3', ('uav1', 'uav2'))
    counterfactual = closest(record, 'uav3', ('uav1', 'uav2'), against=calm_record)
    print(f'uav3 pushed at uav1: closest {actual:.3f} m, against the unreacting neighbours {counterfactual:.3f} m')
    assert actual >= counterfactual + 0.3
    assert_recovered(scenario, record, calm_record)


def test_two_followers_pushed_towards_each_other_both_give_way(calm, blind):
    """Both vehicles move, so the counterfactual is the same push in the blind field."""
    calm_record, where = calm
    pushes = {'uav1': toward(where, 'uav1', 'uav2'), 'uav2': toward(where, 'uav2', 'uav1')}
    scenario, record = fly(pushed(spec_of(), pushes))
    blind_spec, blind_calm = blind
    _, blind_record = fly(pushed(blind_spec, pushes))
    assert reference_moved(record, calm_record, 'uav3') >= 0.1  # the third gives way too
    actual, without = closest(record, 'uav1', ('uav2',)), closest(blind_record, 'uav1', ('uav2',))
    print(f'uav1, uav2 pushed together: closest {actual:.3f} m, blind field {without:.3f} m')
    assert actual >= without + 0.1
    assert_recovered(scenario, record, calm_record)


def test_a_leader_pushed_towards_a_follower_is_given_way(calm, blind):
    """The followers can leave no faster than their inner loops: the gain over the
    counterfactual is smaller than for a pushed follower (docs/formation-control.md)."""
    calm_record, where = calm
    push = {'uav0': toward(where, 'uav0', 'uav1')}
    scenario, record = fly(pushed(spec_of(), push))
    blind_spec, blind_calm = blind
    _, blind_record = fly(pushed(blind_spec, push))
    assert all(reference_moved(record, calm_record, f) >= 0.1 for f in ('uav1', 'uav2', 'uav3'))
    actual = closest(record, 'uav0', ('uav1',))
    counterfactual = closest(record, 'uav0', ('uav1',), against=calm_record)
    print(f'uav0 pushed at uav1: closest {actual:.3f} m, counterfactual {counterfactual:.3f} m, '
          f'blind field {closest(blind_record, "uav0", ("uav1",)):.3f} m')
    assert actual >= counterfactual + 0.1 and actual > closest(blind_record, 'uav0', ('uav1',))
    assert_recovered(scenario, record, calm_record)


def test_the_papers_field_as_written_sees_the_push_and_holds_together():
    """paper_formation_as_written (the field on the measured poses): the neighbours react
    and nothing diverges, though its holds do not settle (docs/formation-control.md)."""
    spec = spec_of(scenario='paper_formation_as_written')
    scenario, calm_record = fly(spec)
    at = int(round(PUSH_START / scenario.clock.sample_time))
    where = {name: v.state[at, :3] for name, v in calm_record.vehicles.items()}
    _, record = fly(pushed(spec, {'uav3': toward(where, 'uav3', 'uav1')}))
    assert all(reference_moved(record, calm_record, n) >= 0.1 for n in ('uav1', 'uav2'))
    actual = closest(record, 'uav3', ('uav1', 'uav2'))
    counterfactual = closest(record, 'uav3', ('uav1', 'uav2'), against=calm_record)
    print(f'as written, uav3 pushed at uav1: closest {actual:.3f} m, counterfactual {counterfactual:.3f} m')
    assert actual > counterfactual
    assert_not_diverged(record, calm_record)


def test_without_the_measured_repulsion_nobody_reacts(calm, blind):
    """The control: the same push in the field blind to the vehicles leaves every other
    reference where its unpushed run has it."""
    _, where = calm
    blind_spec, blind_calm = blind
    _, record = fly(pushed(blind_spec, {'uav3': toward(where, 'uav3', 'uav1')}))
    assert reference_moved(record, blind_calm, 'uav1') == 0.0 and reference_moved(record, blind_calm, 'uav2') == 0.0


@pytest.mark.ros
def test_a_distributed_run_with_a_push_equals_offline(tmp_path, ros_env, processes):
    """The same push, flown by the nodes over DDS: bit-identical to the offline run, so
    what the offline tests above find holds for the nodes too. A shorter flight: the
    push at 14 s in the first hold, before the leader's first step."""
    spec = spec_of(duration=21.0)
    scenario, calm_record = fly(spec)
    at = int(round(14.0 / scenario.clock.sample_time))
    state = {name: v.state[at, :3] for name, v in calm_record.vehicles.items()}
    spec = pushed(spec, {'uav3': push_terms(state['uav1'] - state['uav3'], 14.0, 15.0)})
    _, offline = fly(spec)  # the measured repulsion acts in this flight: uav1's reference gives way
    assert np.max(np.abs(offline.vehicles['uav1'].reference - calm_record.vehicles['uav1'].reference)) >= 0.1
    path = tmp_path / 'pushed.yaml'
    path.write_text(yaml.safe_dump(spec))
    code, out = fleet(['run', path, '--out', tmp_path / 'run', '--quiet', '--no-figures', '--processes', 'single'],
                      ros_env, processes)
    assert code == 0, out
    assert_equals_offline(tmp_path / 'run', parse_scenario(spec))
