"""RecordBuilder bookkeeping the orchestrator acts on (fleet_bringup.collect)."""
import numpy as np

from fleet_bringup.collect import RecordBuilder
from fleet_bringup.scenario import load_scenario
from fsmc_dynamics.frames import odometry_from_state
from fsmc_dynamics.messages import odometry_message, pose_message
from fsmc_dynamics.model import initial_state

SCENARIO = load_scenario('paper_formation', 1.0)  # h = 2 ms, a planner tick every 10 ticks
VEHICLES = [v.name for v in SCENARIO.vehicles]


def builder_with(references: dict[str, list[int]], odometry_ticks: list[int]) -> RecordBuilder:
    builder = RecordBuilder(SCENARIO)
    clock = SCENARIO.clock
    for index, name in enumerate(VEHICLES):
        for tick in odometry_ticks:
            state = initial_state((float(index), float(tick), 1.0))
            builder.on_odom(name, odometry_message(odometry_from_state(state), clock.stamp_ns(tick), f'{name}/base_link'))
        for tick in references.get(name, []):
            builder.on_reference(name, pose_message([0.0, 0.0, 1.0, 0.0], clock.stamp_ns(tick)))
    return builder


def test_a_planner_that_never_published_restarts_at_the_start():
    assert builder_with({}, [0, 1]).planner_resume() is None


def test_after_a_complete_planner_tick_the_next_one():
    builder = builder_with({name: [0, 10, 20] for name in VEHICLES}, list(range(25)))
    assert builder.planner_resume() == (30, {})


def test_a_tick_published_to_some_vehicles_only_is_planned_again_from_the_record():
    """Killed between its publishes of tick 20: two vehicles got theirs and moved on (their
    odometry of tick 20 will not come again), two wait at tick 20."""
    references = {name: [0, 10, 20] if name in VEHICLES[:2] else [0, 10] for name in VEHICLES}
    builder = builder_with(references, list(range(21)))
    tick, states = builder.planner_resume()
    assert tick == 20
    assert sorted(states) == sorted(VEHICLES)
    for index, name in enumerate(VEHICLES):
        assert np.allclose(states[name][:3], [index, 20.0, 1.0])
