"""``make latency-check``: how soon `fleet run` reacts, as distributions on this host.

The suite checks that each reaction happens, in order and named; how soon it happens
on a shared 2-core host is a distribution, measured here in ``--trials`` runs of each
kind (the paper formation, lockstep, each run on a domain of its own), half of them
beside one CPU-bound process (``--busy``), and reported as p50 / p95 / max:

* ``kill_named_s``: a node killed in flight (SIGKILL to ``/uav2/controller``) until the
  line naming it and its exit code;
* ``foreign_named_s``: a stranger node of this process publishing on
  ``/uav1/reference_pose`` in flight, from its publisher's creation until the line
  naming it;
* ``stop_s``: SIGINT to `fleet run` in flight until every node process is gone.

Prints one line per trial and one per measure; writes ``OUT/results.json``.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from fleet_bringup.bench.realtime_check import busy_loop

MEASURES = ('kill_named_s', 'foreign_named_s', 'stop_s')
LINE_TIMEOUT = 120.0  # s for any awaited line of a run


class FleetRunLines:
    """A started `fleet run` whose output lines are kept with their arrival times."""

    def __init__(self, args: list[str], env: dict[str, str], log: Path) -> None:
        self.process = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                        start_new_session=True)
        self.lines: list[tuple[float, str]] = []
        self.log = log
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self.lines.append((time.monotonic(), line))

    def wait_for(self, text: str, timeout: float = LINE_TIMEOUT) -> float:
        """The arrival time of the first line containing ``text``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = next((at for at, line in self.lines if text in line), None)
            if found is not None:
                return found
            if self.process.poll() is not None and not self.reader.is_alive():
                break
            time.sleep(0.005)
        raise RuntimeError(f'no line with {text!r} (log: {self.log})')

    def close(self) -> None:
        """Ends the run (SIGINT, then SIGKILL) and writes its output to the log."""
        if self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, signal.SIGINT)
            try:
                self.process.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait()
        self.reader.join(timeout=10)
        self.log.write_text(''.join(line for _, line in self.lines))


def node_pids(out: Path) -> dict[str, int]:
    return json.loads((out / 'pids.json').read_text())


def alive(pid: int) -> bool:
    try:
        with open(f'/proc/{pid}/stat') as stat:
            return stat.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


@contextlib.contextmanager
def flying_run(out: Path, domain: int, duration: float = 600.0):
    """A lockstep paper formation of ``duration`` s, yielded once it flies."""
    from fleet_bringup.run.orchestrator import FLYING
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    out.mkdir(parents=True, exist_ok=True)
    run = FleetRunLines([str(Path(sys.executable).parent / 'fleet'), 'run', 'paper_formation', '--duration',
                         str(duration), '--out', str(out), '--quiet', '--no-figures', '--domain-id', str(domain)], env,
                        out.parent / f'{out.name}.log')
    try:
        run.wait_for(FLYING)
        time.sleep(1.0)  # well in flight
        yield run
    finally:
        run.close()


def kill_named(out: Path, domain: int) -> float:
    with flying_run(out, domain) as run:
        os.kill(node_pids(out)['/uav2/controller'], signal.SIGKILL)
        killed = time.monotonic()
        return run.wait_for('exited with code -9') - killed


def foreign_named(out: Path, domain: int) -> float:
    import rclpy
    from geometry_msgs.msg import PoseStamped

    from fleet_common.qos import LOCKSTEP_QOS
    with flying_run(out, domain) as run:
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        node = rclpy.create_node('stranger', context=context)
        try:
            node.create_publisher(PoseStamped, '/uav1/reference_pose', LOCKSTEP_QOS)
            appeared = time.monotonic()
            return run.wait_for("foreign publisher(s) on the fleet's input topics") - appeared  # by name or by GID
        finally:
            node.destroy_node()
            rclpy.try_shutdown(context=context)


def stop(out: Path, domain: int) -> float:
    with flying_run(out, domain) as run:
        pids = list(node_pids(out).values())
        run.process.send_signal(signal.SIGINT)
        sent = time.monotonic()
        while any(alive(pid) for pid in pids):
            if time.monotonic() - sent > LINE_TIMEOUT:
                raise RuntimeError(f'node processes alive {LINE_TIMEOUT} s after SIGINT: {pids}')
            time.sleep(0.005)
        return time.monotonic() - sent


def summary(values: list[float]) -> dict:
    array = np.asarray(values, dtype=float)
    return {'n': int(array.size), 'p50': float(np.percentile(array, 50)), 'p95': float(np.percentile(array, 95)),
            'max': float(array.max())} if array.size else {'n': 0}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--trials', type=int, default=6, help='runs of each kind (default 6)')
    parser.add_argument('--busy', type=int, default=None,
                        help='of them beside a busy loop (default: half, rounded down)')
    parser.add_argument('--out', default='runs/latency_check')
    args = parser.parse_args(argv)
    if args.trials < 1:
        parser.error(f'--trials: must be >= 1, got {args.trials}')
    busy = args.trials // 2 if args.busy is None else args.busy
    if not 0 <= busy <= args.trials:
        parser.error(f'--busy: must be in [0, --trials = {args.trials}], got {busy}')
    from fleet_bringup.run.process_lifecycle import reserve_domain
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    measures = {'kill_named_s': kill_named, 'foreign_named_s': foreign_named, 'stop_s': stop}
    found: dict[str, dict[str, list[float]]] = {name: {'idle': [], 'busy': []} for name in MEASURES}
    for trial in range(args.trials):
        load = 'busy' if trial >= args.trials - busy else 'idle'
        with busy_loop(load == 'busy'):
            for name, measure in measures.items():
                with reserve_domain() as domain:  # a domain of its own for each run
                    seconds = measure(out / f'{name}_{trial}_{load}', domain)
                found[name][load].append(seconds)
                print(f'trial {trial} ({load}) {name}: {seconds:.3f} s', flush=True)
    results = {name: {'all': summary(loads['idle'] + loads['busy']), 'idle': summary(loads['idle']),
                      'busy': summary(loads['busy']), 'values': loads} for name, loads in found.items()}
    (out / 'results.json').write_text(json.dumps(results, indent=2) + '\n')
    for name, result in results.items():
        line = ', '.join(f"{load} n={s['n']} p50 {s['p50']:.3f} p95 {s['p95']:.3f} max {s['max']:.3f} s"
                         for load, s in ((k, result[k]) for k in ('idle', 'busy')) if s['n'])
        print(f'{name}: {line}')
    print(f'results in {out}/results.json')
    return 0


if __name__ == '__main__':
    sys.exit(main())
