"""The test suite's own reaper: what a test's processes leave behind is found and ended."""
import os
import time

from helpers import Processes, pid_alive


def test_reaper_ends_and_reports_processes_left_behind():
    group = Processes()
    # a parent that starts a child in a session of its own (as `fleet run` starts its
    # nodes) and exits without it
    parent = group.start(['bash', '-c', 'setsid sleep 60 & echo $!; sleep 30'], dict(os.environ))
    orphan = int(parent.stdout.readline())
    # the watcher thread notes it on its own while the parent lives (every 0.5 s; the
    # parent lives until then however slow the machine is)
    deadline = time.monotonic() + 20
    while orphan not in {pid for pid, _ in group.spawned} and time.monotonic() < deadline:
        time.sleep(0.05)
    assert orphan in {pid for pid, _ in group.spawned}
    parent.terminate()
    parent.wait(timeout=10)
    time.sleep(0.3)
    assert pid_alive(orphan)
    group.reap()
    assert group.orphans == [orphan]
    deadline = time.monotonic() + 5
    while pid_alive(orphan) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not pid_alive(orphan)
