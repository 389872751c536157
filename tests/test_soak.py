"""Soak: the paper formation in lockstep for a long simulated time, recorded.

Bounded for the test suite: ``FLEET_SOAK_SECONDS`` simulated seconds (20 by default;
`make soak` runs 600). Checks that no message is lost (the bag holds exactly what every
node published), that the lockstep does not drift (every tick present, on the exact
integer-ns grid, the last one where the duration says), and that no node's memory grows
beyond ``RSS_GROWTH_LIMIT_MB`` from its first sample in flight to its last.
"""
import json
import os
import time
from pathlib import Path

import numpy as np

from fleet_bringup.record.run_record import RunRecord
from fleet_bringup.scenario import load_scenario
from helpers import BIN, bag_counts, pid_alive, published_counts

SOAK_SECONDS = float(os.environ.get('FLEET_SOAK_SECONDS', '20'))
RSS_GROWTH_LIMIT_MB = 20.0


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def nodes_up(out: Path, names) -> bool:
    logs = [out / 'logs' / (name.strip('/').replace('/', '_') + '.log') for name in names]
    return all(log.exists() and ' up: ' in log.read_text() for log in logs)


def test_soak_no_loss_no_drift_bounded_memory(tmp_path, ros_env, processes):
    out = tmp_path / 'soak'
    log = open(tmp_path / 'fleet.log', 'w')
    process = processes.start([str(BIN / 'fleet'), 'run', 'paper_formation', '--duration', str(SOAK_SECONDS),
                               '--out', str(out), '--record', '--quiet', '--no-figures'], ros_env, stdout=log)
    samples: list[dict[str, float]] = []  # RSS per node, every 2 s once every node is up and flying
    flying_since = None
    while process.poll() is None:
        time.sleep(2.0)
        if not (out / 'pids.json').exists():
            continue
        pids = json.loads((out / 'pids.json').read_text())
        if flying_since is None:
            flying_since = time.monotonic() if nodes_up(out, pids) else None
            continue
        rss = {name: rss_mb(pid) for name, pid in pids.items()}
        if time.monotonic() - flying_since > 5.0 and all(v is not None for v in rss.values()):
            samples.append(rss)
    log.close()
    assert process.returncode == 0, (tmp_path / 'fleet.log').read_text()[-3000:]

    scenario = load_scenario('paper_formation', duration=SOAK_SECONDS)
    ticks = scenario.clock.ticks_for(SOAK_SECONDS)
    # no drift: every tick of every vehicle, on the exact grid
    record = RunRecord.load(out / 'trajectory.npz')
    for vehicle in record.vehicles.values():
        assert vehicle.time.shape == (ticks,)
        assert np.array_equal(vehicle.time, np.arange(ticks) * scenario.clock.sample_time_ns / 1e9)
        assert np.all(np.isfinite(vehicle.state)) and np.all(np.isfinite(vehicle.command))
    # no loss: the bag holds exactly what the nodes published: one command per tick, and
    # one odometry per tick plus the protocol's resends when a tick waited (same stamp)
    published = published_counts(out / 'logs')
    in_bag = bag_counts(out / 'bag')
    for topic, count in published.items():
        assert in_bag.get(topic) == count, topic
    for vehicle in record.vehicles:
        assert ticks <= in_bag[f'/{vehicle}/odom'] <= ticks + 50
        assert in_bag[f'/{vehicle}/cmd_wrench'] >= ticks
    assert in_bag['/clock'] == ticks // scenario.clock.planner_period_ticks
    # bounded memory: the first sample in flight against the last one
    assert len(samples) >= 3, f'too few memory samples: {len(samples)}'
    growth = {name: samples[-1][name] - samples[0][name] for name in samples[0]}
    print(f'soak {SOAK_SECONDS} s: RSS growth per node [MB]: {growth}')
    assert max(growth.values()) < RSS_GROWTH_LIMIT_MB, growth
    assert not [pid for pid in json.loads((out / 'pids.json').read_text()).values() if pid_alive(pid)]
