"""Performance measures of a run, computed from a :class:`RunRecord` alone.

Conventions (documented in the README):
* errors are measured minus desired, the desired value being the controller's filtered
  reference (the paper's Figure 4 references are filtered too);
* integrals use the rectangle rule on the tick grid (the command is held over a tick);
* step response of z: the first mission step of z; rise time 10 % to 90 %, settling
  time to the 2 % band, overshoot in % of the step;
* ``control_effort``: integral of |u_i - u_i,hover| per input (u1 about m g) and total;
* formation band ``FORMATION_BAND`` (m) for the settle and relocation times;
* flight: from the first sample at which every vehicle is ``AIRBORNE_HEIGHT`` above the
  ground (z = 0); the closest-approach figures count flight only (the vehicles start on
  the ground closer than they fly).
"""
from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np

from fleet_bringup.record.run_record import RunRecord, VehicleRecord
from fleet_bringup.scenario import Scenario
from fleet_common.jit import kernel

FORMATION_BAND = 0.05
CROSSING_HYSTERESIS = 0.01  # m: a zero crossing of r - R counts from 1 cm on either side
RINGING_PENALTY = 1.0  # formation_cost per extra crossing: about 1 m s of distance error
PAIR_PENALTY = 100.0  # formation_cost per metre closer than the start spacing
SETTLING_BAND = 0.02
AIRBORNE_HEIGHT = 0.5  # m above the ground (z = 0, where the scenarios' vehicles start)


def flight_start(heights: np.ndarray) -> int | None:
    """The first sample at which every vehicle (rows of ``heights``, (n, T)) is
    ``AIRBORNE_HEIGHT`` above the ground; None if that never happens."""
    with np.errstate(invalid='ignore'):
        airborne = np.all(np.asarray(heights, dtype=float) >= AIRBORNE_HEIGHT, axis=0)
    found = np.flatnonzero(airborne)
    return int(found[0]) if found.size else None


def closest(time: np.ndarray, distances: np.ndarray, names: list[str]) -> dict[str, Any]:
    """The smallest finite entry of ``distances`` (T, k), when and between whom (column
    names); Nones if there is none."""
    finite = np.where(np.isfinite(distances), distances, np.inf)
    if not finite.size or not np.isfinite(finite).any():
        return {'distance': None, 'time': None, 'between': None}
    sample, column = np.unravel_index(int(np.argmin(finite)), finite.shape)
    return {'distance': float(finite[sample, column]), 'time': float(time[sample]), 'between': names[column]}


def integral_absolute_error(record: VehicleRecord, axes=('x', 'y', 'z')) -> dict[str, float]:
    """IAE of Eq. 12, total and per axis."""
    h = _step(record)
    # nansum: a realtime run may miss a sample on the tick grid; lockstep runs miss none
    result = {f'iae_{axis}': float(np.nansum(np.abs(record.diag(f'e_{axis}'))) * h) for axis in axes}
    result['iae'] = sum(result[f'iae_{axis}'] for axis in axes)
    return result


def _step(record: VehicleRecord) -> float:
    """The sample time (a realtime record may miss its first samples: their time is NaN)."""
    steps = np.diff(record.time)
    known = np.flatnonzero(np.isfinite(steps))  # the first pair of samples both recorded
    return float(steps[known[0]]) if known.size else 0.0


def step_response(time: np.ndarray, signal: np.ndarray, t_step: float, initial: float, final: float,
                  t_end: float | None = None) -> dict[str, float | None]:
    """Rise time (10-90 %), settling time (2 % band, from the step) and overshoot (%)."""
    window = (time >= t_step) & (time < (t_end if t_end is not None else np.inf))
    t, y = time[window], signal[window]
    amplitude = final - initial
    if t.size == 0 or amplitude == 0.0:
        return {'rise_time': None, 'settling_time': None, 'overshoot': None}
    progress = (y - initial) / amplitude
    above10, above90 = np.flatnonzero(progress >= 0.1), np.flatnonzero(progress >= 0.9)
    rise = float(t[above90[0]] - t[above10[0]]) if above10.size and above90.size else None
    outside = np.flatnonzero(np.abs(y - final) > SETTLING_BAND * abs(amplitude))
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] + 1 < t.size:
        settling = float(t[outside[-1] + 1] - t_step)
    else:
        settling = None
    overshoot = float(max(0.0, np.max(progress) - 1.0) * 100.0)
    return {'rise_time': rise, 'settling_time': settling, 'overshoot': overshoot}


def control_effort(record: VehicleRecord, hover_thrust: float) -> dict[str, float]:
    h = _step(record)
    offsets = np.array([hover_thrust, 0.0, 0.0, 0.0])
    effort = np.nansum(np.abs(record.command - offsets), axis=0) * h
    result = {f'u{i + 1}': float(effort[i]) for i in range(4)}
    result['total'] = float(effort.sum())
    return result


def z_step_of(scenario: Scenario) -> tuple[float, float, float] | None:
    """(time, z before, z after) of the first change of the leader's z waypoint."""
    waypoints = scenario.mission.waypoints if scenario.mission is not None else ()
    for previous, current in zip(waypoints, waypoints[1:]):
        if current.position[2] != previous.position[2]:
            return current.time, previous.position[2], current.position[2]
    return None


def perturbation_start(scenario: Scenario, vehicle: str) -> float | None:
    terms = scenario.vehicle(vehicle).perturbation.terms
    starts = [term.start for axis_terms in terms.values() for term in axis_terms]
    return min(starts) if starts else None


DIVERGENCE_LIMIT = 1e3  # any state beyond it (m, rad, m/s, rad/s): numerically gone
TRACK_LOSS_LIMIT = 10.0  # m of position error against the filtered reference
FLIP_LIMIT = math.pi / 2  # rad of roll or pitch: upside down, which the tilt limit never asks for


@kernel
def left_the_envelope(state, errors) -> bool:
    """A vehicle that has left the track for good: a state that is not finite or beyond
    ``DIVERGENCE_LIMIT``, roll or pitch beyond ``FLIP_LIMIT``, or a position error
    (``errors`` = e_x, e_y, e_z) beyond ``TRACK_LOSS_LIMIT``. The GA parks such a
    candidate and ``diverged`` flags such a run."""
    for j in range(state.shape[0]):
        if not abs(state[j]) <= DIVERGENCE_LIMIT:
            return True
    if abs(state[3]) > FLIP_LIMIT or abs(state[4]) > FLIP_LIMIT:
        return True
    for j in range(3):
        if abs(errors[j]) > TRACK_LOSS_LIMIT:  # a missing (NaN) error is no evidence
            return True
    return False


@kernel
def first_left_the_envelope(states, errors) -> int:
    """Index of the first row of ``states`` (n, 12) and ``errors`` (n, 3) that has left
    the envelope (:func:`left_the_envelope`), or -1."""
    for i in range(states.shape[0]):
        if left_the_envelope(states[i], errors[i]):
            return i
    return -1


FALL_DEPTH = 0.5  # m below both its start and its reference: there is no ground model


def vehicle_lost(state: np.ndarray, start_height: float, reference_height: float | None = None) -> str | None:
    """Why a vehicle in flight is lost for good, judged at once from its state and the
    height it was asked for, or None: it fell (``FALL_DEPTH`` below both where it started
    and its reference: a falling vehicle goes through the ground, which the model does
    not have), flipped past 90 degrees, or its state is not finite or beyond
    ``DIVERGENCE_LIMIT`` (:func:`left_the_envelope`)."""
    floor = start_height if reference_height is None else min(start_height, reference_height)
    if state[2] < floor - FALL_DEPTH:
        return f'fell (z = {state[2]:.2f} m, started at {start_height:.2f} m)'
    if left_the_envelope(state, np.zeros(3)):
        return f'left the flight envelope (roll {state[3]:.2f} rad, pitch {state[4]:.2f} rad)'
    return None


def diverged(record: VehicleRecord) -> bool:
    """The vehicle left the track for good at some sample (:func:`left_the_envelope`)."""
    kept = np.isfinite(record.time)
    errors = np.stack([record.diag(f'e_{axis}') for axis in 'xyz'], axis=1)[kept]
    return first_left_the_envelope(np.ascontiguousarray(record.state[kept]), np.ascontiguousarray(errors)) >= 0


def vehicle_metrics(record: VehicleRecord, scenario: Scenario) -> dict[str, Any]:
    """The single-vehicle measures of Section III-B for one vehicle."""
    metrics: dict[str, Any] = integral_absolute_error(record)
    step = z_step_of(scenario) if record.role == 'leader' else None
    if step is not None:
        t_step, z0, z1 = step
        later = [w.time for w in scenario.mission.waypoints if w.time > t_step]
        response = step_response(record.time, record.state[:, 2], t_step, z0, z1, later[0] if later else None)
        metrics.update({f'{key}_z': value for key, value in response.items()})
    start = perturbation_start(scenario, record.name)
    if start is not None and np.any(record.time >= start):
        after = record.time >= start
        metrics['max_abs_error_after_perturbation'] = {
            axis: float(np.nanmax(np.abs(record.diag(f'e_{axis}')[after])))
            for axis in ('x', 'y', 'z', 'phi', 'theta', 'psi')}
    metrics['control_effort'] = control_effort(record, scenario.model.hover_thrust)
    metrics['saturation_fraction'] = {
        f'u{i + 1}': float(np.nanmean(record.diag(f'saturated_u{i + 1}'))) for i in range(4)}
    metrics['safe_mode_samples'] = int(np.nansum(record.diag('safe_mode')))
    metrics['diverged'] = diverged(record)
    return metrics


def ring_neighbours(positions: np.ndarray, leader: np.ndarray) -> list[tuple[int, int]]:
    """Pairs of followers adjacent in angle around the leader (all pairs when n <= 3)."""
    n = positions.shape[0]
    if n <= 3:
        return list(itertools.combinations(range(n), 2))
    offsets = positions[:, :2] - leader[:2]
    order = list(np.argsort(np.arctan2(offsets[:, 1], offsets[:, 0])))
    return sorted(tuple(sorted((int(order[i]), int(order[(i + 1) % n])))) for i in range(n))


def _settle_time(time: np.ndarray, errors: np.ndarray, t_from: float, t_to: float) -> float | None:
    """Time from ``t_from`` until every error stays inside the band up to ``t_to``."""
    window = (time >= t_from) & (time < t_to)
    t, worst = time[window], np.max(np.abs(errors[window]), axis=1)
    if t.size == 0:
        return None
    outside = np.flatnonzero(worst > FORMATION_BAND)
    if outside.size == 0:
        return 0.0
    if outside[-1] + 1 >= t.size:
        return None
    return float(t[outside[-1] + 1] - t_from)


def closest_approaches(time: np.ndarray, heights: np.ndarray, leader_distance: np.ndarray,
                       pair_distances: np.ndarray, names: list[str], pair_names: list[str]) -> tuple[dict, np.ndarray]:
    """The flight's start (``heights``: the leader's row first, then each follower's) and,
    from then on, the closest approach of any two followers and of a follower to the
    leader (on the ground the start spacing is no approach). Returns them and the pair
    distances, NaN before the flight."""
    first = flight_start(heights)
    flying = np.arange(time.size) >= (time.size if first is None else first)
    found: dict[str, Any] = {'flight_start': float(time[first]) if first is not None else None}
    pair_distances = np.where(flying[:, None], pair_distances, np.nan)
    found['min_pair_distance'], found['min_pair_time'], found['min_pair'] = closest(
        time, pair_distances, pair_names).values()
    (found['min_leader_distance'], found['min_leader_distance_time'],
     found['min_leader_distance_follower']) = closest(time, np.where(flying[:, None], leader_distance.T, np.nan),
                                                      names).values()
    return found, pair_distances


def formation_metrics(record: RunRecord, scenario: Scenario) -> dict[str, Any]:
    leader = record.leader
    followers = record.followers
    formation = scenario.formation
    metrics: dict[str, Any] = {'leader': vehicle_metrics(leader, scenario)}
    metrics['iae'] = metrics['leader']['iae']
    if not followers or formation is None:
        return metrics
    time = leader.time
    leader_pos = leader.state[:, 0:3]
    positions = np.stack([f.state[:, 0:3] for f in followers])  # (n, T, 3)
    leader_distance = np.linalg.norm(positions - leader_pos[None], axis=2)  # (n, T)
    # the final sample: the last one every vehicle has (a realtime record misses some)
    complete = np.flatnonzero(np.all(np.isfinite(positions[:, :, 0]), axis=0) & np.isfinite(leader_pos[:, 0]))
    final = int(complete[-1]) if complete.size else -1
    pairs = ring_neighbours(positions[:, final], leader_pos[final])
    all_pairs = list(itertools.combinations(range(len(followers)), 2))
    pair_distance = {p: np.linalg.norm(positions[p[0]] - positions[p[1]], axis=1) for p in all_pairs}
    names = [f.name for f in followers]
    metrics['radius_R'] = formation.radius
    metrics['spacing_d'] = formation.spacing
    metrics['band_m'] = FORMATION_BAND
    metrics['followers'] = {
        name: {'final_leader_distance': float(leader_distance[i, final]),
               'final_leader_distance_error': float(abs(leader_distance[i, final] - formation.radius)),
               **{key: value for key, value in vehicle_metrics(followers[i], scenario).items()
                  if key in ('iae', 'max_abs_error_after_perturbation', 'diverged', 'safe_mode_samples')}}
        for i, name in enumerate(names)}
    metrics['pairs'] = {
        f'{names[i]}-{names[j]}': {'final_distance': float(pair_distance[(i, j)][final]),
                                   'final_distance_error': float(abs(pair_distance[(i, j)][final] - formation.spacing)),
                                   'neighbours': (i, j) in pairs}
        for i, j in all_pairs}
    metrics['max_final_leader_distance_error'] = max(v['final_leader_distance_error']
                                                     for v in metrics['followers'].values())
    metrics['max_final_pair_distance_error'] = max(
        (v['final_distance_error'] for v in metrics['pairs'].values() if v['neighbours']), default=0.0)
    end = float(np.nanmax(time)) if np.isfinite(time).any() else 0.0  # a record may end in unfilled ticks
    steps = [t for t in scenario.step_times() if t < end]
    r_errors = (leader_distance - formation.radius).T
    # one follower has no neighbours: no pair error (as max_final_pair_distance_error)
    d_errors = np.stack([pair_distance[p] - formation.spacing for p in pairs], axis=1) if pairs \
        else np.zeros((time.size, 1))
    all_distances = np.stack([pair_distance[p] for p in all_pairs], axis=1) if all_pairs \
        else np.zeros((time.size, 0))
    pair_names = [f'{names[i]}-{names[j]}' for i, j in all_pairs]
    found, all_distances = closest_approaches(time, np.vstack([leader.state[:, 2], positions[:, :, 2]]),
                                              leader_distance, all_distances, names, pair_names)
    metrics.update(found)
    step = float(time[1] - time[0]) if time.size > 1 else 0.0
    metrics['distance_iae'] = float(step * (np.abs(r_errors).sum() + (np.abs(d_errors).sum() if pairs else 0.0)))
    bounds = [0.0] + steps + [end + 1e-9]
    metrics['holds'] = [hold_metrics(time, r_errors, d_errors, all_distances, names, t0, t1, pair_names)
                        for t0, t1 in zip(bounds[:-1], bounds[1:])]
    return metrics


def formation_cost(metrics: dict[str, Any], min_pair: float = 1.0) -> float:
    """``fleet tune``'s cost of a formation run: the IAE of the distance errors
    (``distance_iae``: every follower's |r - R| and every neighbour pair's |r_ij - d|),
    plus ``RINGING_PENALTY`` per zero crossing beyond 2 of one follower in one hold, plus
    ``PAIR_PENALTY`` per metre any pair came closer than ``min_pair`` (the start spacing)."""
    extra_crossings = sum(max(0, count - 2) for hold in metrics['holds'] for count in hold['crossings'].values())
    closest = metrics['min_pair_distance']
    too_close = max(0.0, min_pair - closest) if closest is not None else 0.0
    return metrics['distance_iae'] + RINGING_PENALTY * extra_crossings + PAIR_PENALTY * too_close


def zero_crossings(errors: np.ndarray, hysteresis: float = CROSSING_HYSTERESIS) -> int:
    """Sign changes of ``errors`` that go from beyond +hysteresis to beyond -hysteresis
    or back: ringing, without counting the noise of a settled error around zero."""
    crossings, side = 0, 0
    for value in np.asarray(errors, dtype=float):
        now = 1 if value > hysteresis else (-1 if value < -hysteresis else 0)
        if now and side and now != side:
            crossings += 1
        side = now or side
    return crossings


def hold_metrics(time: np.ndarray, r_errors: np.ndarray, d_errors: np.ndarray, pair_distances: np.ndarray,
                 names: list[str], t0: float, t1: float, pair_names: list[str] | None = None) -> dict[str, Any]:
    """One hold [t0, t1) between leader steps: settle times into the band (followers'
    |r - R|, neighbours' |r_ij - d|, both), zero crossings of r - R and the peak |r - R|
    per follower, the closest pair (NaN distances, such as samples before the flight,
    do not count) with when and which, and the errors at the hold's last sample. A hold
    with no sample (a run that ended, or lost its record, before it) has None for each."""
    window = (time >= t0) & (time < t1)
    time_to_R, time_to_d = _settle_time(time, r_errors, t0, t1), _settle_time(time, d_errors, t0, t1)
    samples = np.flatnonzero(window)
    last = samples[-1] if samples.size else None

    def worst(values: np.ndarray) -> float | None:  # the largest finite |value|
        finite = np.abs(values[np.isfinite(values)])
        return float(np.max(finite)) if finite.size else None

    pair_names = pair_names or [f'pair{k}' for k in range(pair_distances.shape[1] if pair_distances.ndim > 1 else 0)]
    nearest = closest(time[window], pair_distances[window], pair_names)
    return {
        'start': float(t0), 'end': float(time[last]) if last is not None else None,
        'time_to_R': time_to_R, 'time_to_d': time_to_d,
        'settle_time': None if time_to_R is None or time_to_d is None else max(time_to_R, time_to_d),
        'crossings': {name: zero_crossings(r_errors[window, i]) for i, name in enumerate(names)},
        'peak_excursion': {name: worst(r_errors[window, i]) for i, name in enumerate(names)},
        'min_pair_distance': nearest['distance'], 'min_pair_time': nearest['time'], 'min_pair': nearest['between'],
        'end_leader_distance_error': worst(r_errors[last]) if last is not None else None,
        'end_pair_distance_error': worst(d_errors[last]) if last is not None else None,
    }


def run_metrics(record: RunRecord, scenario: Scenario) -> dict[str, Any]:
    """metrics.json content: single-vehicle keys at the top for a leader-only fleet,
    formation keys when there are followers; timing from the record's meta."""
    if record.followers:
        metrics = formation_metrics(record, scenario)
    else:
        metrics = vehicle_metrics(record.leader, scenario)
    duration = record.meta.get('duration', scenario.duration)
    wall = record.meta.get('wall_time_s')
    metrics.update({'scenario': scenario.name, 'sample_time': record.sample_time,
                    'planner_period': record.meta.get('planner_period'),
                    'duration': duration, 'mode': record.meta.get('mode'),
                    'wall_time_s': wall,
                    'realtime_factor': (duration / wall) if wall else None})
    metrics['parameter_changes'] = record.meta.get('parameter_changes', [])
    metrics['commands'] = record.meta.get('commands', [])
    for key in ('tick_latency_ms_median', 'tick_latency_ms_p99', 'message_counts', 'states_from_logs'):
        if key in record.meta:
            metrics[key] = record.meta[key]
    return _clean(metrics)


def _clean(value: Any) -> Any:
    """JSON-safe: numpy scalars to float, NaN/Inf to None, tuple keys to strings."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value
