"""End-to-end: `fleet run` refuses a bad scenario, names a node that dies, stalls or falls,
and restarts one that dies when asked."""
import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from fleet_bringup.record.run_record import RunRecord
from fleet_bringup.scenario import load_scenario
from helpers import (
    BIN,
    OutputReader,
    assert_equals_offline,
    bag_counts,
    fleet,
    metrics,
    pid_alive,
)
from run_files import assert_all_reaped, run_pids, write_variant


def test_bad_scenario_refused_before_anything_starts(tmp_path, ros_env, processes):
    bad = write_variant(tmp_path, 'paper_formation', {'controller.fsmc.alpha': 1.3})
    code, out = fleet(['run', bad, '--out', tmp_path / 'run'], ros_env, processes)
    assert code == 2
    assert 'controller.fsmc.alpha: must be in (0, 1), got 1.3' in out, out
    assert not (tmp_path / 'run').exists()


def flying_run(tmp_path, ros_env, processes, node: str) -> tuple[OutputReader, Path, int]:
    """A 60 s per-node paper_formation run, in flight: its output, its folder and the PID
    of ``node``."""
    out_dir = tmp_path / 'run'
    process = processes.start([str(BIN / 'fleet'), 'run', 'paper_formation', '--duration', '60', '--out',
                               str(out_dir), '--quiet', '--no-figures'], ros_env)
    reader = OutputReader(process)
    reader.wait_until_flying()
    time.sleep(1.0)  # a second into the flight; what follows waits on events
    return reader, out_dir, run_pids(out_dir)[node]


def test_killed_node_is_detected_and_named(tmp_path, ros_env, processes):
    reader, out_dir, victim = flying_run(tmp_path, ros_env, processes, '/uav2/controller')
    os.kill(victim, signal.SIGKILL)
    killed_at = time.monotonic()
    code, output = reader.finish(timeout=60)
    assert code == 1, output
    named = [i for i, (_, line) in enumerate(reader.lines) if '/uav2/controller' in line and 'exited with code -9' in line]
    assert named and reader.lines[named[0]][0] > killed_at, output
    # named at once, before the report (the metrics line) is written (how soon after the
    # kill: `make latency-check`)
    report = [i for i, (_, line) in enumerate(reader.lines) if line.startswith('{')]
    assert report and report[0] > named[0], output
    assert 'exited with code -9' in metrics(out_dir)['run']['failure']
    assert_all_reaped(out_dir)


def test_a_fleet_not_up_within_the_startup_timeout_fails_named(tmp_path, ros_env, processes):
    """Half a fleet (the other half never starts): after ``timeouts.startup`` the run
    fails, naming what is missing, and every node it started is reaped."""
    path = write_variant(tmp_path, 'paper_formation', {'timeouts': {'startup': 4.0}})
    out = tmp_path / 'run'
    started = time.monotonic()
    code, output = fleet(['run', path, '--only', 'planner,uav0,uav1', '--duration', '2', '--out', out, '--quiet',
                          '--processes', 'single', '--no-figures'],
                         ros_env, processes)
    assert code == 1, output
    assert 'graph incomplete after 4.0 s' in output and '/uav2/odom (no publisher)' in output, output
    assert time.monotonic() - started < 60
    assert_all_reaped(out)


def test_unresponsive_node_is_named_after_the_step_timeout(tmp_path, ros_env, processes):
    reader, out_dir, victim = flying_run(tmp_path, ros_env, processes, '/uav1/dynamics')
    os.kill(victim, signal.SIGSTOP)  # alive but silent
    try:
        code, output = reader.finish(timeout=60)
    finally:
        os.kill(victim, signal.SIGCONT) if pid_alive(victim) else None
    assert code == 1, output
    # the stall's own line names the silent node, and only it (the start-up line names every node)
    stall = [line for line in output.splitlines() if 'lockstep stalled' in line]
    assert stall and stall[0].endswith("from ['/uav1/dynamics']"), output
    assert_all_reaped(out_dir)


@pytest.mark.parametrize('victim', ['/uav2/controller', '/uav2/dynamics', '/planner'])
def test_killed_node_is_restarted_and_the_run_completes(victim, tmp_path, ros_env, processes):
    out_dir = tmp_path / 'run'
    process = processes.start([str(BIN / 'fleet'), 'run', 'paper_formation', '--duration', '4', '--out',
                               str(out_dir), '--quiet', '--no-figures', '--restart', '--record'], ros_env)
    reader = OutputReader(process)
    reader.wait_until_flying()
    time.sleep(1.0)
    first = run_pids(out_dir)[victim]
    # --cpu-affinity vehicle (the default): uav2's two processes on its CPU, every thread
    allowed = sorted(os.sched_getaffinity(0))
    expected = set(allowed) if victim == '/planner' or len(allowed) < 2 else {allowed[2 % len(allowed)]}
    assert {os.sched_getaffinity(int(t)) == expected for t in os.listdir(f'/proc/{first}/task')} == {True}
    os.kill(first, signal.SIGKILL)
    deadline = time.monotonic() + 30
    while run_pids(out_dir)[victim] == first and time.monotonic() < deadline:
        time.sleep(0.05)
    restarted = run_pids(out_dir)[victim]
    assert restarted != first
    while os.sched_getaffinity(restarted) != expected and time.monotonic() < deadline:
        time.sleep(0.05)  # it pins itself as it imports fsmc_dynamics, before any thread starts
    assert os.sched_getaffinity(restarted) == expected  # the restarted one too
    code, output = reader.finish(timeout=300)
    assert code == 0, output
    assert 'restarting' in output
    result = metrics(out_dir)
    assert result['run']['restarts'] == {victim: 1}
    record = RunRecord.load(out_dir / 'trajectory.npz')
    state = record.vehicles['uav2'].state
    assert state.shape[0] == 2000  # every tick of 4 s at 2 ms
    assert not result['followers']['uav2']['diverged']
    assert np.all(np.isfinite(state))
    assert_all_reaped(out_dir)
    # the bag, from the publication logs of the killed process and its successor: what
    # the first wrote before SIGKILL is kept, the successor's repeats are not recorded twice
    from fleet_bringup.record.bags import stamp_defects
    assert stamp_defects(out_dir / 'bag') == {}
    assert bag_counts(out_dir / 'bag')['/uav2/controller_state'] == 2000
    assert not (out_dir / 'publication_logs').exists()
    if victim.endswith('dynamics'):
        # it carried on from the last odometry the fleet saw: no jump back to the start,
        # and the run is the offline one up to the rounding of that odometry
        assert (out_dir / 'params' / 'uav2_dynamics_resume.yaml').exists()
        assert np.max(np.abs(np.diff(state[:, :3], axis=0))) < 0.01
        assert_equals_offline(out_dir, load_scenario('paper_formation', duration=4.0), tolerance=1e-6)


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_a_falling_vehicle_fails_the_run_named_while_it_falls(mode, tmp_path, ros_env, processes):
    """Rotors that cannot lift the vehicle (at most 10 N against m g = 13.7 N): every
    vehicle falls from its start, and the run says so as it happens, exit 1."""
    path = write_variant(tmp_path, 'paper_formation', {'vehicle_model': {'thrust_limits': [0.0, 10.0]}})
    out = tmp_path / 'run'
    layout = ['--processes', 'single'] if mode == 'lockstep' else []  # realtime: its default layout
    code, output = fleet(['run', path, '--duration', '20', '--mode', mode, '--out', out, '--quiet', '--no-figures',
                          *layout], ros_env, processes)
    assert code == 1, output
    assert re.search(r'run failed: uav\d fell \(z = -\d+\.\d\d m, started at 0\.00 m\) at t = \d+\.\d\d s', output), output
    failed_at = float(re.search(r'fell .* at t = (\d+\.\d+) s', output).group(1))
    # 0.5 m below the start after about 0.9 s of falling at 3 m/s^2: at 2.3 s of simulated
    # time in lockstep, named in flight (the look comes every 0.5 s of wall time, so how much
    # later in simulated time depends on the fleet's speed), before the run's 20 s are over;
    # in realtime t is wall time since the start, and the fall begins with the first command,
    # which waits for the planner's first reference (later on a busy host)
    assert failed_at < (20.0 if mode == 'lockstep' else 8.0), failed_at
    assert_all_reaped(out)
