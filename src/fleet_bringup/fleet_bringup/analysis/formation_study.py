"""``fleet formation-study``: the ways of turning the field's force into references, compared.

Each variant is a set of ``formation.*`` keys applied to the shipped formation scenarios,
flown offline on both planes (the paper's 4-D distances, ``3d``, and the level field,
``horizontal``). The table reports, over the relocations (every hold after the first),
the worst time into the 5 cm band, the most zero crossings of r - R of one follower in
one hold, the worst end-of-hold errors, and the closest pair over the whole run; the
first hold (assembly from the ground) is reported apart. docs/formation-control.md holds
the table as measured.
"""
from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from fleet_bringup.analysis.metrics import run_metrics
from fleet_bringup.scenario import load_scenario
from fleet_bringup.sim.offline import simulate

# the target each relocation must meet (settle within 10 s; the paper reports about 13 s)
TARGET_SETTLE = 10.0
TARGET_CROSSINGS = 2
TARGET_MIN_PAIR = 1.0  # m: the start is 1 m apart, so 'at least' allows rounding (1e-9 m)
TARGET_END_ERROR = 0.02

# each method alone (no measured repulsion) but the last, the shipped one
VARIANTS: dict[str, dict[str, Any]] = {
    'second order on measured poses (k_a 2, k_r 4, c 2.8)': {
        'reference': 'second_order', 'field_at': 'measured', 'leader_feedforward': False,
        'tracking_integral': 0.0, 'k_a': 2.0, 'k_r': 4.0, 'damping': 2.8, 'measured_repulsion': 0.0},
    'gradient flow on measured poses': {
        'reference': 'gradient_flow', 'field_at': 'measured', 'leader_feedforward': False,
        'tracking_integral': 0.0, 'measured_repulsion': 0.0},
    'gradient flow on measured poses + leader feed-forward': {
        'reference': 'gradient_flow', 'field_at': 'measured', 'leader_feedforward': True,
        'tracking_integral': 0.0, 'measured_repulsion': 0.0},
    'second order on reference points + leader feed-forward': {
        'reference': 'second_order', 'field_at': 'reference', 'leader_feedforward': True,
        'tracking_integral': 0.0, 'measured_repulsion': 0.0},
    'gradient flow on reference points + leader feed-forward': {
        'reference': 'gradient_flow', 'field_at': 'reference', 'leader_feedforward': True,
        'tracking_integral': 0.0, 'measured_repulsion': 0.0},
    'gradient flow on reference points + leader feed-forward + tracking integral': {
        'reference': 'gradient_flow', 'field_at': 'reference', 'leader_feedforward': True,
        'tracking_integral': 1.0, 'measured_repulsion': 0.0},
    'the same + repulsion on measured positions (default)': {
        'reference': 'gradient_flow', 'field_at': 'reference', 'leader_feedforward': True,
        'tracking_integral': 1.0, 'measured_repulsion': 0.5},
}
SCENARIOS = ('paper_formation', 'paper_formation_perturbed', 'formation_6')
PLANES = ('3d', 'horizontal')


def summarise(metrics: dict[str, Any]) -> dict[str, Any]:
    """One table row from a run's metrics: relocations (holds after the first) and assembly."""
    holds = metrics['holds']
    relocations = holds[1:]
    settles = [h['settle_time'] for h in relocations]
    row = {
        'assembly_settle_s': holds[0]['settle_time'],
        'worst_relocation_settle_s': None if not settles or None in settles else max(settles),
        'max_crossings': max((max(h['crossings'].values()) for h in relocations), default=None),
        'max_peak_excursion_m': max((max(h['peak_excursion'].values()) for h in relocations), default=None),
        'min_pair_distance_m': metrics['min_pair_distance'],
        'max_end_leader_distance_error_m': max((h['end_leader_distance_error'] for h in relocations), default=None),
        'max_end_pair_distance_error_m': max((h['end_pair_distance_error'] for h in relocations), default=None),
    }
    row['meets_targets'] = bool(
        row['worst_relocation_settle_s'] is not None and row['worst_relocation_settle_s'] <= TARGET_SETTLE
        and row['max_crossings'] <= TARGET_CROSSINGS and row['min_pair_distance_m'] >= TARGET_MIN_PAIR - 1e-9
        and row['max_end_leader_distance_error_m'] <= TARGET_END_ERROR
        and row['max_end_pair_distance_error_m'] <= TARGET_END_ERROR)
    return row


def study_one(job: tuple[str, str, str, float | None]) -> dict[str, Any]:
    variant, scenario_name, plane, duration = job
    overrides = {f'formation.{key}': value for key, value in VARIANTS[variant].items()}
    overrides['formation.plane'] = plane
    scenario = load_scenario(scenario_name, duration, overrides=overrides)
    metrics = run_metrics(simulate(scenario), scenario)
    return {'variant': variant, 'scenario': scenario_name, 'plane': plane, **summarise(metrics)}


def run_study(variants=tuple(VARIANTS), scenarios=SCENARIOS, planes=PLANES, duration: float | None = None,
              workers: int = 2) -> list[dict[str, Any]]:
    jobs = [(v, s, p, duration) for v in variants for s in scenarios for p in planes]
    if workers <= 1:
        return [study_one(job) for job in jobs]
    with ProcessPoolExecutor(workers) as pool:
        return list(pool.map(study_one, jobs))


def markdown_table(rows: list[dict[str, Any]]) -> str:
    columns = ('variant', 'scenario', 'plane', 'assembly_settle_s', 'worst_relocation_settle_s', 'max_crossings',
               'max_peak_excursion_m', 'min_pair_distance_m', 'max_end_leader_distance_error_m',
               'max_end_pair_distance_error_m', 'meets_targets')
    headers = ('method', 'scenario', 'plane', 'assembly [s]', 'relocation [s]', 'crossings', 'peak [m]',
               'min pair [m]', 'end r-R [m]', 'end r_ij-d [m]', 'targets')

    def cell(value: Any) -> str:
        if value is None:
            return 'never'
        if isinstance(value, bool):
            return 'met' if value else 'missed'
        if isinstance(value, float):
            return f'{value:.3f}'
        return str(value)
    lines = ['| ' + ' | '.join(headers) + ' |', '|' + '---|' * len(headers)]
    lines += ['| ' + ' | '.join(cell(row[c]) for c in columns) + ' |' for row in rows]
    return '\n'.join(lines)


def cmd_formation_study(args: argparse.Namespace) -> int:
    rows = run_study(scenarios=args.scenario or SCENARIOS, duration=args.duration, workers=args.workers)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'study.json').write_text(json.dumps(rows, indent=2) + '\n')
    table = markdown_table(rows)
    (out / 'study.md').write_text(table + '\n')
    print(table)
    print(f'table in {out}/study.md, rows in {out}/study.json')
    return 0


def add_parser(sub) -> None:
    study = sub.add_parser('formation-study', help='compare the ways of turning the field into references')
    study.add_argument('--scenario', action='append', help='formation scenario (repeatable; default the three shipped)')
    study.add_argument('--duration', type=float, help='override the scenario duration [s]')
    study.add_argument('--workers', type=int, default=2)
    study.add_argument('--out', default='runs/formation_study')
    study.set_defaults(func=cmd_formation_study)
