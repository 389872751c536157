"""One fleet over two hosts: two network namespaces joined by a veth pair
(fleet_bringup.run.two_hosts), DDS over UDP on that pair only, one `fleet run --only` on
each side, as two machines would run it (docs/multi-host.md)."""
from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from fleet_bringup.record.run_record import RunRecord
from fleet_bringup.run.two_hosts import NO_DISPLAY, SPLIT, TwoHosts, split_fleet_run
from fleet_bringup.scenario import load_scenario, resolve_scenario_path
from helpers import BIN, OutputReader, assert_equals_offline, metrics, pid_alive, wait_until

SIDE_A, SIDE_B = SPLIT
HEIGHT_PROBE = str(Path(__file__).with_name('height_probe.py'))
START_ATTEMPTS = 3  # start-ups tried when discovery over the pair stays incomplete
LOST_B_FROM_A = 'lost contact with uav2, uav3 at t = '


@pytest.fixture
def link():
    hosts = TwoHosts()
    with hosts:
        yield hosts


class Side(OutputReader):
    """One host's `fleet run`."""

    def __init__(self, processes, host, peer, env, args, out) -> None:
        self.out = out
        super().__init__(processes.start(host.command([BIN / 'fleet', *args, '--out', out]),
                                         host.environment(env, peer)))

    def node_pids(self) -> list[int]:
        return list(json.loads((self.out / 'pids.json').read_text()).values())


def start_both(processes, link, env, tmp_path, args) -> tuple[Side, Side]:
    common = ['run', *map(str, args), '--quiet', '--domain-id', env['ROS_DOMAIN_ID'], *NO_DISPLAY]
    return (Side(processes, link.a, link.b, env, [*common, '--only', SIDE_A], tmp_path / 'a'),
            Side(processes, link.b, link.a, env, [*common, '--only', SIDE_B], tmp_path / 'b'))


def flying_sides(sides: tuple[Side, Side]) -> tuple[Side, Side]:
    """The two sides, once both fly (side b's graph completes over the pair after side a's)."""
    sides[0].wait_until_flying()
    sides[1].wait_until_flying(timeout=60)
    return sides


def link_counters(host) -> dict[str, int]:
    result = subprocess.run(['ip', '-n', host.namespace, '-s', '-j', 'link', 'show', 'dev', host.device],
                            capture_output=True, text=True, check=True)
    stats = json.loads(result.stdout)[0]['stats64']
    return {'tx_bytes': stats['tx']['bytes'], 'tx_packets': stats['tx']['packets']}


def only_the_pair_and_loopback(host) -> bool:
    """The namespace's addresses: loopback, and on the pair its address (and the
    pair's IPv6 link-local one)."""
    result = subprocess.run(['ip', '-n', host.namespace, '-j', 'addr'], capture_output=True, text=True, check=True)
    links = {link['ifname']: {a['local'] for a in link.get('addr_info', [])} for link in json.loads(result.stdout)}
    pair = {a for a in links.pop(host.device, set()) if not a.startswith('fe80:')}
    return set(links) == {'lo'} and links['lo'] <= {'127.0.0.1', '::1'} and pair == {host.address}


@pytest.mark.parametrize('loss', [0.0, 0.02])
def test_split_fleet_over_udp_equals_the_offline_run(loss, link, tmp_path, ros_env):
    assert only_the_pair_and_loopback(link.a) and only_the_pair_and_loopback(link.b)
    duration = 3.0
    out = tmp_path
    sides = split_fleet_run(duration, out, int(ros_env['ROS_DOMAIN_ID']), link, loss)  # both exit 0
    scenario = load_scenario('paper_formation', duration=duration)
    for side, result in zip('ab', sides):
        assert_equals_offline(out / side, scenario)
        assert result['run']['failure'] is None
    counters = [link_counters(host) for host in (link.a, link.b)]
    # the fleet's traffic crossed the link both ways: no shared memory between the sides
    assert min(c['tx_bytes'] for c in counters) > 1_000_000, counters
    sent = sum(c['tx_packets'] for c in counters)
    dropped = link.dropped_packets()
    if loss:  # the drops happened, at about the rate asked for (binomial over >10^4 packets)
        assert 0.5 * loss < dropped / (sent + dropped) < 1.5 * loss, (dropped, sent)
    else:
        assert dropped == 0


def test_killed_host_is_named_by_the_other_side_which_ends_with_its_report(link, tmp_path, ros_env, processes):
    side_a, side_b = flying_sides(start_both(processes, link, ros_env, tmp_path, ['paper_formation', '--duration', 60]))
    time.sleep(1.0)
    b_nodes = side_b.node_pids()
    killed = time.monotonic()
    side_b.process.send_signal(signal.SIGKILL)
    # its nodes end with it (PR_SET_PDEATHSIG): no orphan flies on
    assert wait_until(lambda: not any(pid_alive(pid) for pid in b_nodes), timeout=30.0), b_nodes
    code, output = side_a.finish(timeout=180)
    assert code == 1, output
    named_at = side_a.first(LOST_B_FROM_A)
    assert named_at is not None, output
    assert named_at > killed, output
    t = float(re.search(LOST_B_FROM_A + r'([0-9.]+) s', output).group(1))
    assert t > 0.1  # in flight, not at start-up
    result = metrics(side_a.out)
    assert result['run']['failure'].startswith(LOST_B_FROM_A)
    assert 'their nodes left the ROS graph' in result['run']['failure']
    assert (side_a.out / 'figures').is_dir()  # the report, of the flight up to the loss
    record = RunRecord.load(side_a.out / 'trajectory.npz')
    assert record.vehicles['uav0'].time.size == pytest.approx(t / 0.002, abs=60)
    side_b.finish(timeout=10)


def leader_and_follower(tmp_path) -> str:
    """The paper formation's leader and one follower on a gentle climb: what two realtime
    vehicles fly on the two cores both namespaces share (helpers.leader_alone)."""
    spec = yaml.safe_load(resolve_scenario_path('paper_formation').read_text())
    spec.update(name='leader_and_follower', vehicles=spec['vehicles'][:3:2],
                mission={'waypoints': [{'time': 0.0, 'position': [-1.0, 0.0, 1.5]}]})
    path = tmp_path / 'leader_and_follower.yaml'
    path.write_text(yaml.safe_dump(spec))
    return str(path)


def test_realtime_split_flies_and_a_cut_link_is_named_on_both_sides(link, tmp_path, ros_env, processes):
    scenario_path = leader_and_follower(tmp_path)
    common = ['run', scenario_path, '--mode', 'realtime', '--duration', '60', '--quiet',
              '--domain-id', ros_env['ROS_DOMAIN_ID'], *NO_DISPLAY]
    side_a, side_b = flying_sides((Side(processes, link.a, link.b, ros_env, [*common, '--only', 'planner,uav0'],
                                        tmp_path / 'a'),
                                   Side(processes, link.b, link.a, ros_env, [*common, '--only', 'uav2'], tmp_path / 'b')))
    # side b's follower, as a node on its host sees it from the cut on (its run ends
    # timeouts.step after the cut)
    heights = OutputReader(processes.start(link.b.command([sys.executable, HEIGHT_PROBE, '/uav2/odom', '15.0']),
                                           link.b.environment(ros_env, link.a)))
    heights.wait_for('first', 60)
    time.sleep(12.0)  # in flight: take-off to 1.5 m and the follower's formation
    cut = time.monotonic()
    link.cut()
    outputs = {}
    for side, lost in ((side_a, 'lost contact with uav2 at t = '), (side_b, 'lost contact with planner, uav0 at t = ')):
        code, outputs[side.out.name] = side.finish(timeout=180)
        assert code == 1, outputs
        named_at = side.first(lost)
        assert named_at is not None, outputs
        assert named_at > cut, outputs
        failure = metrics(side.out)['run']['failure']
        # a cut link leaves the other side's nodes in the graph (their leases have not run
        # out): named as silent, not as gone
        assert failure.startswith(lost) and 'their nodes are still in the graph but silent' in failure, failure
    # before the cut (timeouts.step before it was named) both vehicles flew, and the
    # follower kept its distance R to the leader
    scenario = load_scenario(scenario_path)
    named_t = float(re.search(r'lost contact with uav2 at t = ([0-9.]+) s', outputs['a']).group(1))
    h = scenario.sample_time
    flying = slice(round(5.0 / h), round((named_t - scenario.timeouts.step - 0.5) / h))
    assert flying.stop - flying.start > round(3.0 / h), named_t
    record = RunRecord.load(side_a.out / 'trajectory.npz')
    leader, follower = record.vehicles['uav0'].state[flying], record.vehicles['uav2'].state[flying]
    # realtime: the monitor bins wall-stamped samples on the tick grid and keeps what it got
    both = np.isfinite(leader[:, 0]) & np.isfinite(follower[:, 0])
    assert both.mean() > 0.9, both.mean()  # the record holds (nearly) every tick of both
    assert np.min(leader[both, 2]) > 0.5 and np.min(follower[both, 2]) > 0.5
    distance = np.linalg.norm(leader[both, :2] - follower[both, :2], axis=1)
    last = distance[-max(both.sum() // 4, 1):]  # the last quarter of the samples before the cut
    assert np.max(np.abs(last - scenario.formation.radius)) < 0.3, last
    # after the cut, its references gone stale, side b's follower holds where it was
    heights.wait_for('done', 60)
    after = [(float(at), float(z)) for at, z in (line.split()[1:] for _, line in heights.lines if line.startswith('z '))
             if float(at) > cut + 0.5]
    assert len(after) > 50, heights.output[-2000:]  # every tenth message of about 2.5 s at 500 Hz
    z = np.array([z for _, z in after])
    assert np.max(np.abs(z - z[0])) < 0.3 and np.min(z) > 0.5, z
