"""A top-view animation of a run (``fleet report BAG --animation``), from its record.

Each frame shows what the 3-D display shows (``fleet_display.scene``), seen from above:
every vehicle with its heading, its trail and its reference point, the circle of radius
R around the leader (R as the run's parameter changes set it) and the leader's current
waypoint. ``speed`` simulated seconds pass per second of video. GIF through Pillow;
MP4 through ffmpeg, where it is installed.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from fleet_bringup.record.run_record import RunRecord
from fleet_bringup.scenario import Scenario
from fleet_common.validation import ConfigError
from fleet_display.scene import circle_points
from formation_planner.potential_field import formation_radius

ANIMATION_FORMATS = ('gif', 'mp4')


def radius_schedule(initial: float, followers: int, changes: Sequence[dict[str, Any]]) -> list[tuple[float, float]]:
    """(time, R) from the start and at each change of the planner's R or d (Eq. 47)."""
    schedule = [(0.0, initial)]
    for change in changes:
        if change['node'] != '/planner':
            continue
        if change['name'] == 'formation.radius':
            schedule.append((float(change['time']), float(change['new'])))
        elif change['name'] == 'formation.spacing' and followers >= 2:
            schedule.append((float(change['time']), formation_radius(float(change['new']), followers)))
    return schedule


def value_at(schedule: Sequence[tuple[float, float]], t: float) -> float:
    value = schedule[0][1]
    for time, new in schedule:
        if time <= t:
            value = new
    return value


def frame_indices(times: np.ndarray, fps: float, speed: float) -> np.ndarray:
    """Sample indices of the frames: one every ``speed / fps`` simulated seconds, the
    last sample included."""
    finite = np.flatnonzero(np.isfinite(times))
    if finite.size == 0:
        raise ConfigError('animation: the record holds no sample')
    wanted = np.arange(times[finite[0]], times[finite[-1]] + 1e-9, speed / fps)
    indices = finite[np.searchsorted(times[finite], wanted).clip(0, finite.size - 1)]
    return np.unique(np.append(indices, finite[-1]))


def check_animation(kind: str, fps: float, speed: float, animation) -> None:
    if kind not in ANIMATION_FORMATS:
        raise ConfigError(f'--animation-format: expected one of {list(ANIMATION_FORMATS)}, got {kind!r}')
    if not (fps > 0 and speed > 0 and math.isfinite(fps * speed)):
        raise ConfigError(f'animation: fps and speed must be > 0, got {fps!r} and {speed!r}')
    if kind == 'mp4' and not animation.writers.is_available('ffmpeg'):
        raise ConfigError('--animation-format: mp4 needs ffmpeg on the PATH, which is not there; use gif')


def top_view_axes(plt, record: RunRecord):
    """A square figure framing every vehicle's and reference's path, seen from above."""
    vehicles = list(record.vehicles.values())
    positions = np.concatenate([v.state[:, :2] for v in vehicles] + [v.reference[:, :2] for v in vehicles])
    low, high = np.nanmin(positions, axis=0), np.nanmax(positions, axis=0)
    margin = max(0.5, 0.1 * float(np.max(high - low)))
    figure, axes = plt.subplots(figsize=(6, 6), dpi=80)
    axes.set_xlim(low[0] - margin, high[0] + margin)
    axes.set_ylim(low[1] - margin, high[1] + margin)
    axes.set_aspect('equal')
    axes.set_xlabel('x [m]')
    axes.set_ylabel('y [m]')
    axes.grid(True, alpha=0.3)
    return figure, axes


def vehicle_artists(axes, record: RunRecord) -> dict[str, dict]:
    """Per kind (body, heading, trail, reference), each vehicle's line, in its colour."""
    palette = [f'tab:{c}' for c in ('blue', 'orange', 'green', 'purple', 'brown', 'pink', 'gray', 'olive', 'cyan')]
    colors = {v.name: 'tab:red' if v.role == 'leader' else palette[i % len(palette)]
              for i, v in enumerate(record.followers)}
    colors[record.leader.name] = 'tab:red'
    vehicles = list(record.vehicles.values())
    return {'bodies': {v.name: axes.plot([], [], 'o', color=colors[v.name], label=v.name)[0] for v in vehicles},
            'headings': {v.name: axes.plot([], [], '-', color=colors[v.name], linewidth=2)[0] for v in vehicles},
            'trails': {v.name: axes.plot([], [], '-', color=colors[v.name], linewidth=0.8, alpha=0.6)[0]
                       for v in vehicles},
            'references': {v.name: axes.plot([], [], 'x', color=colors[v.name], alpha=0.7)[0] for v in vehicles}}


def write_animation(record: RunRecord, scenario: Scenario, path: Path, changes: Sequence[dict[str, Any]] = (),
                    fps: float = 10.0, speed: float = 5.0, trail: float = 2.0, progress: bool = False) -> int:
    """Writes the animation to ``path`` (.gif or .mp4); returns its number of frames."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib import animation

    kind = path.suffix.lstrip('.')
    check_animation(kind, fps, speed, animation)
    vehicles = list(record.vehicles.values())
    leader = record.leader
    times = leader.time
    indices = frame_indices(times, fps, speed)
    trail_samples = max(1, round(trail / record.sample_time))
    radii = (radius_schedule(scenario.formation.radius, len(record.followers), changes)
             if scenario.formation is not None else None)
    figure, axes = top_view_axes(plt, record)
    artists = vehicle_artists(axes, record)
    circle = axes.plot([], [], '--', color='tab:green', linewidth=0.8)[0]
    waypoint = axes.plot([], [], 's', color='tab:red', fillstyle='none', markersize=10, label='waypoint')[0]
    title = axes.set_title('')
    axes.legend(loc='upper right', fontsize='small')

    def draw(index: int):
        t = float(times[index])
        for vehicle in vehicles:
            state = vehicle.state[index]
            name = vehicle.name
            artists['bodies'][name].set_data([state[0]], [state[1]])
            tip = state[:2] + 0.3 * np.array([math.cos(state[5]), math.sin(state[5])])
            artists['headings'][name].set_data([state[0], tip[0]], [state[1], tip[1]])
            path_xy = vehicle.state[max(0, index - trail_samples):index + 1, :2]
            artists['trails'][name].set_data(path_xy[:, 0], path_xy[:, 1])
            artists['references'][name].set_data([vehicle.reference[index, 0]], [vehicle.reference[index, 1]])
        if radii is not None:
            ring = circle_points(leader.state[index, :3], value_at(radii, t))
            circle.set_data(ring[:, 0], ring[:, 1])
        target = scenario.mission.waypoint_at(t).position if scenario.mission is not None \
            else leader.reference[index, :3]  # no mission: the commanded goal's way
        waypoint.set_data([target[0]], [target[1]])
        title.set_text(f'{record.scenario}: t = {t:6.2f} s')
        return [line for kind_lines in artists.values() for line in kind_lines.values()] + [circle, waypoint, title]

    writer = animation.PillowWriter(fps=fps) if kind == 'gif' else animation.FFMpegWriter(fps=fps)
    movie = animation.FuncAnimation(figure, draw, frames=[int(i) for i in indices], blit=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    from tqdm import tqdm
    with tqdm(total=len(indices), desc='animation', unit='frame', disable=not progress) as bar:
        movie.save(str(path), writer=writer, progress_callback=lambda done, total: bar.update(1))
    plt.close(figure)
    return len(indices)
