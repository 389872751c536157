import copy
import math

import pytest
import yaml

from fleet_bringup.scenario import load_scenario, parse_scenario, resolve_scenario_path, shipped_scenarios
from fleet_common.validation import ConfigError


def base():
    return yaml.safe_load(resolve_scenario_path('paper_formation').read_text())


def test_shipped_scenarios_load():
    names = shipped_scenarios()
    for required in ('paper_single', 'paper_formation', 'paper_formation_perturbed', 'formation_6'):
        assert required in names
    for name in names:
        load_scenario(name)


def test_paper_formation_numbers():
    scenario = load_scenario('paper_formation')
    assert scenario.formation.radius == 1.5
    assert scenario.formation.spacing == pytest.approx(2.598, abs=1e-3)
    assert scenario.leader.initial_position == (-1.0, 0.0, 0.0)
    assert [f.initial_position for f in scenario.followers] == [(0, 0, 0), (1, 0, 0), (0, 2, 0)]
    assert [w.position for w in scenario.mission.waypoints] == [(i, i, 3) for i in range(1, 7)]
    assert scenario.controller.fsmc.k_z == 2 and scenario.controller.fsmc.alpha == 0.0124


def test_perturbed_scenario_has_eqs_68_69_on_followers():
    scenario = load_scenario('paper_formation_perturbed')
    for follower in scenario.followers:
        t = 30.0
        nu = follower.perturbation(t)
        assert nu[0:3] == pytest.approx([1.0 + 0.1 * math.sin(2 * math.pi * t / 1.2)] * 3)
        assert nu[3:6] == pytest.approx([1.0 + 0.3 * math.sin(2 * math.pi * t / 1.8)] * 3)
        assert not follower.perturbation(22.9).any()
    assert scenario.leader.perturbation.is_zero()


def mutate(path, value):
    spec = base()
    node = spec
    for key in path[:-1]:
        node = node.setdefault(key, {}) if isinstance(node, dict) else node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return spec


@pytest.mark.parametrize('path, value, message', [
    (('vehicle_model', 'mass'), 0, 'vehicle_model.mass: must be > 0, got 0.0'),
    (('vehicle_model', 'mass'), 'heavy', "vehicle_model.mass: expected a number, got 'heavy'"),
    (('controller', 'fsmc', 'alpha'), 1.5, 'controller.fsmc.alpha: must be in (0, 1), got 1.5'),
    (('controller', 'pd', 'kp_x'), -3.0, 'controller.pd.kp_x: must be >= 0 and finite, got -3.0'),
    (('vehicles', 0, 'role'), 'follower', 'exactly one vehicle must have role leader'),
    (('vehicles', 1, 'name'), 'uav2', 'duplicate vehicle name'),
    (('vehicles', 1, 'name'), 'uav-1', 'vehicles[1].name'),
    (('formation', 'spacing'), 2.0, 'formation.spacing'),
    (('formation', 'radius'), -1.0, 'formation.radius: must be > 0, got -1.0'),
    (('formation', 'radious'), 1.0, "formation: unknown key(s) ['radious'], allowed ['damping', 'field_at', 'heading_weight',"),
    (('sample_tim',), 0.001, 'sample_tim'),
    (('duration',), -5, 'duration: must be > 0, got -5.0'),
    (('planner_period',), 0.0213, 'planner_period: must be a whole multiple of sample_time 0.002, got 0.0213'),
    (('mission', 'waypoints'), [], 'mission.waypoints: expected a non-empty list, got []'),
    (('vehicles', 0, 'initial_position'), [0, 0], 'vehicles[0].initial_position: expected 3 numbers, got [0, 0]'),
    (('vehicles', 2, 'perturbation'), {'x': {'offset': 'a'}},
     "vehicles[2].perturbation.x.offset: expected a number, got 'a'"),
    (('display', 'rate'), -1, 'display.rate: must be >= 0, got -1.0'),
    (('display', 'rate'), 100, 'display.rate: at most 1 / planner_period = 50 Hz'),
    (('display', 'trails'), 1, "display: unknown key(s) ['trails']"),
])
def test_bad_values_are_refused_naming_key_value_and_allowed_range(path, value, message):
    with pytest.raises(ConfigError) as error:
        parse_scenario(mutate(path, value))
    assert message in str(error.value)


def test_unknown_scenario_name_lists_shipped():
    with pytest.raises(ConfigError, match='paper_single'):
        resolve_scenario_path('no_such_scenario')


def test_params_file_overrides_gains(tmp_path):
    params = tmp_path / 'best.yaml'
    params.write_text(yaml.safe_dump({'controller': {'fsmc': {'alpha': 0.3}, 'pd': {'kp_x': 12.0}}}))
    scenario = load_scenario('paper_formation', params_file=params)
    assert scenario.controller.fsmc.alpha == 0.3 and scenario.controller.pd.kp_x == 12.0
    assert scenario.controller.fsmc.k_z == 2  # untouched keys stay


def test_spec_is_not_mutated_by_parsing():
    spec = base()
    before = copy.deepcopy(spec)
    parse_scenario(spec)
    assert spec == before


def test_the_display_node_is_a_node_of_the_fleet_unless_its_rate_is_zero():
    from fleet_bringup.run.node_params import node_parameters
    nodes = node_parameters(parse_scenario(base()), 'lockstep')
    display = nodes['/display']
    assert display['display.rate'] == 20.0 and display['formation.radius'] == 1.5 and display['use_sim_time']
    assert display['vehicles'] == nodes['/planner']['vehicles'] and display['mission'] == nodes['/planner']['mission']
    assert '/display' not in node_parameters(parse_scenario(mutate(('display', 'rate'), 0)), 'lockstep')
