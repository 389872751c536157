"""Termination signals to a live `fleet run` (bad messages: test_faults_live.py)."""
import json
import signal
import time

from helpers import BIN, pid_alive, signal_and_time_the_stop


def test_sigterm_stops_the_run_with_143(tmp_path, ros_env, processes):
    out = tmp_path / 'run'
    process = processes.start([str(BIN / 'fleet'), 'run', 'paper_formation', '--duration', '60', '--out', str(out),
                               '--quiet'], ros_env)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / 'pids.json').exists():
        time.sleep(0.2)
    time.sleep(5.0)
    pids = list(json.loads((out / 'pids.json').read_text()).values())
    children_gone, output = signal_and_time_the_stop(process, signal.SIGTERM, pids)
    assert process.returncode == 143, output
    assert children_gone < 5.0, children_gone
    assert not [p for p in pids if pid_alive(p)]
    assert json.loads((out / 'metrics.json').read_text())['run']['failure'] == 'interrupted by SIGTERM'
