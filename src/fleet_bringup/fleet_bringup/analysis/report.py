"""Writes a run's report: metrics.json, figures and the trajectory archive."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

from fleet_bringup.analysis.metrics import run_metrics
from fleet_bringup.record.run_record import RunRecord
from fleet_bringup.scenario import Scenario


def write_report(record: RunRecord, scenario: Scenario, out: Path, extra: dict[str, Any] | None = None,
                 figures_wanted: Callable[[], bool] = lambda: True) -> dict[str, Any]:
    """metrics.json and trajectory.npz, then the figures, each group only while
    ``figures_wanted()`` (an interrupted `fleet run` skips what is left)."""
    out.mkdir(parents=True, exist_ok=True)
    metrics = run_metrics(record, scenario)
    if extra:
        metrics.update(extra)
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=2, sort_keys=True) + '\n')
    record.save(out / 'trajectory.npz')
    if not figures_wanted():
        return metrics
    from fleet_bringup.analysis.figures import formation_figures, single_vehicle_figures  # matplotlib: only a run that draws loads it
    figures = out / 'figures'
    if record.followers and scenario.formation is not None and figures_wanted():
        formation_figures(record, scenario.formation.radius, scenario.formation.spacing, figures,
                          metrics['holds'], changes=metrics['parameter_changes'])
    if figures_wanted():
        leader_changes = [c for c in metrics['parameter_changes'] if c['node'] == f'/{record.leader.name}/controller']
        single_vehicle_figures({record.leader.name: record.leader}, figures / record.leader.name, leader_changes)
    return metrics
