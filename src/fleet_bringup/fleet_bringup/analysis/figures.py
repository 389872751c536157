"""PNG figures in the style of the paper's Figures 4-7 (single vehicle), 10-21 (formation)."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from fleet_bringup.analysis.metrics import FORMATION_BAND, ring_neighbours  # noqa: E402
from fleet_bringup.record.run_record import RunRecord, VehicleRecord  # noqa: E402

AXES = ('x', 'y', 'z')


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def single_vehicle_figures(records: Mapping[str, VehicleRecord], out: Path,
                           changes: Sequence[Mapping] = ()) -> list[Path]:
    """Figures 4-7 with one line per labelled record (one record, or one per alpha);
    ``changes`` (parameter changes) are marked on the tracking, error and input figures."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    first = next(iter(records.values()))
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, axis in enumerate(AXES):
        axes[i].plot(first.time, first.reference[:, i], 'k--', lw=1, label='raw reference')
        axes[i].plot(first.time, first.diag(f'{axis}_d'), 'C0', label='filtered reference')
        axes[i].set_ylabel(f'{axis} [m]')
    axes[0].legend(loc='best')
    axes[-1].set_xlabel('t [s]')
    fig.suptitle('References (cf. Figure 4)')
    paths.append(_save(fig, out / 'fig4_references.png'))

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, axis in enumerate(AXES):
        axes[i].plot(first.time, first.diag(f'{axis}_d'), 'k--', lw=1, label='desired')
        for label, record in records.items():
            axes[i].plot(record.time, record.state[:, i], lw=1, label=label)
        axes[i].set_ylabel(f'{axis} [m]')
    axes[0].legend(loc='best', fontsize=8)
    axes[-1].set_xlabel('t [s]')
    mark_changes(axes, changes)
    fig.suptitle('Tracking (cf. Figure 5)')
    paths.append(_save(fig, out / 'fig5_tracking.png'))

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, axis in enumerate(AXES):
        for label, record in records.items():
            axes[i].plot(record.time, record.diag(f'e_{axis}'), lw=1, label=label)
        axes[i].set_ylabel(f'e_{axis} [m]')
    axes[0].legend(loc='best', fontsize=8)
    axes[-1].set_xlabel('t [s]')
    mark_changes(axes, changes)
    fig.suptitle('Tracking errors (cf. Figure 6)')
    paths.append(_save(fig, out / 'fig6_errors.png'))

    fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
    units = ('N', 'N m', 'N m', 'N m')
    for i in range(4):
        for label, record in records.items():
            axes[i].plot(record.time, record.command[:, i], lw=0.8, label=label)
        axes[i].set_ylabel(f'u{i + 1} [{units[i]}]')
    axes[0].legend(loc='best', fontsize=8)
    axes[-1].set_xlabel('t [s]')
    mark_changes(axes, changes)
    fig.suptitle('Control efforts (cf. Figure 7)')
    paths.append(_save(fig, out / 'fig7_control.png'))
    return paths


def mark_changes(axes, changes: Sequence[Mapping]) -> None:
    """Each parameter change (``parameter_changes`` of metrics.json) as a labelled line."""
    for ax in np.atleast_1d(axes):
        for change in changes:
            ax.axvline(change['time'], color='C6', ls='-.', lw=0.8)
    top = np.atleast_1d(axes)[0]
    for change in changes:
        top.annotate(f"{change['node']} {change['name']} = {change['new']:g}", (change['time'], 0.0),
                     xycoords=('data', 'axes fraction'), xytext=(2, 2), textcoords='offset points',
                     fontsize=6, color='C6', rotation=90)


def mark_holds(ax, holds: Sequence[Mapping], target: float, band: float, settle_key: str) -> None:
    """Each leader step (dotted), the band around ``target`` (shaded) and the time each
    hold's distances entered it for good (dashed, labelled; 'never' if they did not)."""
    ax.axhspan(target - band, target + band, color='grey', alpha=0.2, lw=0, label=f'{band * 100:.0f} cm band')
    for hold in holds:
        if hold['start'] > 0.0:
            ax.axvline(hold['start'], color='grey', ls=':', lw=0.8)
        settle = hold[settle_key]
        label = 'never' if settle is None else f'{settle:.1f} s'
        if settle is not None:
            ax.axvline(hold['start'] + settle, color='k', ls='--', lw=0.6)
        ax.annotate(label, (hold['start'] + (settle or 0.0), 1.0), xycoords=('data', 'axes fraction'),
                    xytext=(2, -10), textcoords='offset points', fontsize=7)


def formation_figures(record: RunRecord, radius: float, spacing: float, out: Path,
                      holds: Sequence[Mapping] = (), band: float = FORMATION_BAND,
                      changes: Sequence[Mapping] = ()) -> list[Path]:
    """3-D and top views (Figures 10-16, 19), distance to the leader (17, 20), pairs (18, 21);
    ``holds`` (metrics.json's) mark the leader's steps, the band and the settle times,
    ``changes`` the parameter changes."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    leader, followers = record.leader, record.followers
    fig = plt.figure(figsize=(12, 5.5))
    ax3d = fig.add_subplot(1, 2, 1, projection='3d')
    top = fig.add_subplot(1, 2, 2)
    for i, vehicle in enumerate([leader, *followers]):
        style = dict(color=f'C{i}', lw=1.2 if vehicle is leader else 0.9)
        p = vehicle.state
        ax3d.plot(p[:, 0], p[:, 1], p[:, 2], label=vehicle.name, **style)
        top.plot(p[:, 0], p[:, 1], label=vehicle.name, **style)
        top.plot(p[-1, 0], p[-1, 1], 'o', color=f'C{i}')
        ax3d.scatter(p[-1, 0], p[-1, 1], p[-1, 2], color=f'C{i}')
    circle = np.linspace(0.0, 2 * np.pi, 100)
    end = leader.state[-1]
    top.plot(end[0] + radius * np.cos(circle), end[1] + radius * np.sin(circle), 'k:', lw=0.8, label='R')
    ax3d.set_xlabel('x [m]')
    ax3d.set_ylabel('y [m]')
    ax3d.set_zlabel('z [m]')
    top.set_xlabel('x [m]')
    top.set_ylabel('y [m]')
    top.set_aspect('equal', 'datalim')
    top.legend(loc='best', fontsize=8)
    fig.suptitle('Team trajectories, 3-D and top view (cf. Figures 16, 19)')
    paths.append(_save(fig, out / 'formation_paths.png'))

    if followers:
        time = leader.time
        fig, ax = plt.subplots(figsize=(8, 4))
        for vehicle in followers:
            ax.plot(time, np.linalg.norm(vehicle.state[:, 0:3] - leader.state[:, 0:3], axis=1), label=vehicle.name)
        ax.axhline(radius, color='k', ls='--', lw=0.8, label=f'R = {radius:.3f} m')
        mark_holds(ax, holds, radius, band, 'time_to_R')
        mark_changes(ax, changes)
        ax.set_xlabel('t [s]')
        ax.set_ylabel('distance to leader [m]')
        ax.legend(loc='best', fontsize=8)
        fig.suptitle('Distance of each follower to the leader (cf. Figures 17, 20)')
        paths.append(_save(fig, out / 'leader_distance.png'))

        positions = np.stack([f.state[:, 0:3] for f in followers])
        fig, ax = plt.subplots(figsize=(8, 4))
        for i, j in ring_neighbours(positions[:, -1], leader.state[-1, 0:3]):
            ax.plot(time, np.linalg.norm(positions[i] - positions[j], axis=1),
                    label=f'{followers[i].name}-{followers[j].name}')
        ax.axhline(spacing, color='k', ls='--', lw=0.8, label=f'd = {spacing:.3f} m')
        mark_holds(ax, holds, spacing, band, 'time_to_d')
        mark_changes(ax, changes)
        ax.set_xlabel('t [s]')
        ax.set_ylabel('neighbour distance [m]')
        ax.legend(loc='best', fontsize=8)
        fig.suptitle('Distance between neighbouring followers (cf. Figures 18, 21)')
        paths.append(_save(fig, out / 'pair_distance.png'))
    return paths

