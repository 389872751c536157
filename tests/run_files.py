"""A `fleet run`'s files for a test: the scenario variants it flies and the process ids
the run left in OUT."""
import json

import yaml

from fleet_bringup.scenario import resolve_scenario_path
from helpers import pid_alive


def run_pids(out):
    return json.loads((out / 'pids.json').read_text())


def assert_all_reaped(out):
    alive = {name: pid for name, pid in run_pids(out).items() if pid_alive(pid)}
    assert not alive, f'node processes survived the run: {alive}'
    spinners = out / 'idle_spin_pids.json'
    alive = {cpu: pid for cpu, pid in (json.loads(spinners.read_text()) if spinners.exists() else {}).items()
             if pid_alive(pid)}
    assert not alive, f'--cpu-idle spin helpers survived the run: {alive}'


def write_variant(tmp_path, base, changes, name='variant'):
    spec = yaml.safe_load(resolve_scenario_path(base).read_text())
    for key, value in changes.items():
        node = spec
        parts = key.split('.')
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    path = tmp_path / f'{name}.yaml'
    path.write_text(yaml.safe_dump(spec))
    return path
