"""Termination signals to a live `fleet run` (bad messages: test_faults_live.py)."""
import json
import signal
import time

import pytest

from helpers import BIN, OutputReader, finalized_bag_messages, fleet, pid_alive, signal_and_time_the_stop


def test_sigterm_in_flight_stops_the_run_at_once_with_143(tmp_path, ros_env, processes):
    out = tmp_path / 'run'
    run = OutputReader(processes.start([str(BIN / 'fleet'), 'run', 'paper_formation', '--duration', '600', '--out',
                                        str(out), '--quiet', '--processes', 'single', '--no-figures'], ros_env))
    run.wait_until_flying()
    pids = list(json.loads((out / 'pids.json').read_text()).values())
    sent = time.monotonic()
    children_gone, output = signal_and_time_the_stop(run, signal.SIGTERM, pids, timeout=60)
    assert run.process.returncode == 143, output
    # the flight stops at once: the whole run, report included, ends long before its 600 s
    assert time.monotonic() - sent < 60, output
    assert not [p for p in pids if pid_alive(p)]
    result = json.loads((out / 'metrics.json').read_text())
    assert result['run']['failure'] == 'interrupted by SIGTERM during flight', result['run']['failure']


# each stage of a run interrupted as it begins (orchestrator.FLEET_INTERRUPT_AT: the run
# sends itself the signal), SIGINT and SIGTERM in turn; the flight itself is interrupted
# from outside by the test above and test_recording.py::test_ctrl_c_finalizes_the_bag_and_reaps_every_node
STAGE_SIGNALS = [('start-up', 'INT'), ('drain', 'TERM'), ('stop', 'INT'), ('bag', 'TERM'), ('report', 'INT')]


@pytest.mark.parametrize('stage, sig', STAGE_SIGNALS, ids=[stage for stage, _ in STAGE_SIGNALS])
def test_a_signal_at_each_stage_ends_the_run_cleanly(stage, sig, tmp_path, ros_env, processes):
    out = tmp_path / 'run'
    env = dict(ros_env, FLEET_INTERRUPT_AT=f'{stage}:{sig}')
    code, output = fleet(['run', 'paper_formation', '--duration', '0.5', '--out', out, '--quiet', '--processes',
                          'single', '--record'], env, processes)
    assert code == 128 + signal.Signals[f'SIG{sig}'], output
    assert 'Traceback' not in output, output
    pids = json.loads((out / 'pids.json').read_text()).values()
    assert not [p for p in pids if pid_alive(p)]  # (and the fixture finds no orphan)
    finalized_bag_messages(out / 'bag')  # the bag is whole: MCAP summary and metadata agree
    result = json.loads((out / 'metrics.json').read_text())
    assert result['run']['failure'] == f'interrupted by SIG{sig} during {stage}', result['run']['failure']
    if stage == 'start-up':  # nothing flew: no record to report on; the line says what it waited for
        assert not (out / 'figures').exists()
        assert 'fleet: start-up interrupted while waiting for the graph: ' in output, output
    else:  # one signal: the whole report
        assert (out / 'trajectory.npz').exists() and len(list((out / 'figures').rglob('*.png'))) >= 4


def test_a_second_signal_skips_the_figures(tmp_path, ros_env, processes):
    out = tmp_path / 'run'
    env = dict(ros_env, FLEET_INTERRUPT_AT='drain:INT,figures:INT')
    code, output = fleet(['run', 'paper_formation', '--duration', '0.5', '--out', out, '--quiet', '--processes',
                          'single'], env, processes)
    assert code == 130, output
    assert 'Traceback' not in output
    assert 'second interrupt: figures skipped' in output
    assert (out / 'metrics.json').exists() and (out / 'trajectory.npz').exists()
    assert not list(out.rglob('*.png'))


def test_a_bad_interrupt_plan_is_refused_named(tmp_path, ros_env, processes):
    env = dict(ros_env, FLEET_INTERRUPT_AT='landing:INT')
    code, output = fleet(['run', 'paper_formation', '--duration', '0.5', '--out', tmp_path, '--quiet', '--processes',
                          'single', '--no-figures'], env, processes)
    assert code == 2 and "FLEET_INTERRUPT_AT: expected STAGE:INT or STAGE:TERM" in output and "'landing:INT'" in output
