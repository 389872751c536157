"""The fleet's Fast DDS profiles (fleet_common/fastdds_profile.xml for the nodes,
fastdds_monitor_profile.xml for `fleet run`'s own process): chosen before rclpy starts, a
user's own profiles file kept, files Fast DDS itself reads without error, and what the
nodes' one is for: a reliable reader gets a sample it missed back within the heartbeat.
What the monitor's announcements are for is tested live in test_shared_graph.py."""
import os
import select
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest

from fleet_common.dds_profile import (
    FASTDDS_PROFILES_FILE_VARIABLE,
    FLEET_DDS_PROFILE_FILE,
    MONITOR_DDS_PROFILE_FILE,
    node_dds_environment,
    use_fleet_dds_profile,
)
from fleet_common.validation import ConfigError

NAMESPACE = '{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}'


def _duration_ns(element) -> int:
    return int(element.find(f'{NAMESPACE}sec').text) * 10**9 + int(element.find(f'{NAMESPACE}nanosec').text)


def test_the_fleet_profile_is_chosen_when_none_is_set():
    environ = {}
    assert use_fleet_dds_profile(environ) == str(FLEET_DDS_PROFILE_FILE)
    assert environ == {FASTDDS_PROFILES_FILE_VARIABLE: str(FLEET_DDS_PROFILE_FILE)}
    writer = ElementTree.parse(FLEET_DDS_PROFILE_FILE).getroot().find(f'{NAMESPACE}data_writer')
    assert writer.get('is_default_profile') == 'true'  # applies to every writer rmw_fastrtps creates
    assert _duration_ns(writer.find(f'{NAMESPACE}times/{NAMESPACE}heartbeatPeriod')) == 50_000_000


def test_a_monitor_chooses_its_own_profile_and_hands_its_nodes_theirs():
    environ = {'ROS_DOMAIN_ID': '7'}
    assert use_fleet_dds_profile(environ, monitor=True) == str(MONITOR_DDS_PROFILE_FILE)
    assert node_dds_environment(environ) == {'ROS_DOMAIN_ID': '7',
                                             FASTDDS_PROFILES_FILE_VARIABLE: str(FLEET_DDS_PROFILE_FILE)}
    assert environ[FASTDDS_PROFILES_FILE_VARIABLE] == str(MONITOR_DDS_PROFILE_FILE)  # its own stays
    fastdds = {'FLEET_DDS_PROFILE': 'fastdds'}
    assert use_fleet_dds_profile(fastdds, monitor=True) is None and node_dds_environment(fastdds) == fastdds


def test_the_monitor_profile_is_the_nodes_one_and_announces_the_participant_every_tenth_of_a_second():
    nodes, monitor = (ElementTree.parse(path).getroot() for path in (FLEET_DDS_PROFILE_FILE, MONITOR_DDS_PROFILE_FILE))

    def writer_text(root) -> str:
        return ElementTree.canonicalize(ElementTree.tostring(root.find(f'{NAMESPACE}data_writer')), strip_text=True)
    assert writer_text(monitor) == writer_text(nodes)
    participant = monitor.find(f'{NAMESPACE}participant')
    assert participant.get('is_default_profile') == 'true'
    announcement = participant.find(f'{NAMESPACE}rtps/{NAMESPACE}builtin/{NAMESPACE}discovery_config/'
                                    f'{NAMESPACE}leaseAnnouncement')
    assert _duration_ns(announcement) == 100_000_000
    assert nodes.find(f'{NAMESPACE}participant') is None  # the nodes announce on Fast DDS's 3 s


def test_a_users_own_profiles_file_is_kept():
    environ = {FASTDDS_PROFILES_FILE_VARIABLE: '/home/me/my_profiles.xml'}
    assert use_fleet_dds_profile(environ) == '/home/me/my_profiles.xml'
    assert environ == {FASTDDS_PROFILES_FILE_VARIABLE: '/home/me/my_profiles.xml'}
    assert use_fleet_dds_profile(environ, monitor=True) == '/home/me/my_profiles.xml'
    assert node_dds_environment(environ) == environ  # the nodes read the user's file too


def test_fastdds_choice_leaves_fast_dds_on_its_defaults():
    environ = {'FLEET_DDS_PROFILE': 'fastdds'}
    assert use_fleet_dds_profile(environ) is None
    assert FASTDDS_PROFILES_FILE_VARIABLE not in environ


def test_an_unknown_choice_is_refused_by_name():
    with pytest.raises(ConfigError, match=r"FLEET_DDS_PROFILE: expected one of \['fleet', 'fastdds'\], got 'fast'"):
        use_fleet_dds_profile({'FLEET_DDS_PROFILE': 'fast'})


PARTICIPANT = ('import rclpy; from std_msgs.msg import String; rclpy.init(); node = rclpy.create_node("probe"); '
               'node.create_publisher(String, "probe", 10); node.destroy_node(); rclpy.shutdown(); print("done")')


def _participant_output(env, profiles_file) -> str:
    env = {**env, FASTDDS_PROFILES_FILE_VARIABLE: str(profiles_file)}
    result = subprocess.run([sys.executable, '-c', PARTICIPANT], env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return result.stdout + result.stderr


@pytest.mark.parametrize('profile', [FLEET_DDS_PROFILE_FILE, MONITOR_DDS_PROFILE_FILE], ids=lambda p: p.name)
def test_fast_dds_reads_the_profile_without_error(profile, ros_env, tmp_path):
    assert 'XMLPARSER' not in _participant_output(ros_env, profile)
    # the check can fail: a profile Fast DDS cannot parse is reported on the same output
    broken = tmp_path / 'broken.xml'
    broken.write_text(profile.read_text().replace('<sec>0</sec>', '<sec>zero</sec>'))
    assert 'XMLPARSER' in _participant_output(ros_env, broken)


def test_a_node_refuses_an_unknown_profile_choice_before_it_starts(ros_env):
    result = subprocess.run([sys.executable, '-m', 'fsmc_dynamics.dynamics_node'],
                            env={**ros_env, 'FLEET_DDS_PROFILE': 'bogus'}, capture_output=True, text=True, timeout=120)
    assert result.returncode != 0
    assert "FLEET_DDS_PROFILE: expected one of ['fleet', 'fastdds'], got 'bogus'" in result.stderr


PEER = str(Path(__file__).with_name('dds_loss_peer.py'))


class Lines:
    """A child's output lines, each awaited with a deadline (a stuck peer fails the test
    instead of hanging it); read from the pipe's descriptor, past its text wrapper."""

    def __init__(self, process) -> None:
        self.process, self.buffer = process, b''

    def next(self, prefix: str, timeout: float = 30.0) -> str:
        """The next line that starts with ``prefix`` (rclpy's logs come between)."""
        deadline = time.monotonic() + timeout
        while True:
            while b'\n' in self.buffer:
                line, self.buffer = self.buffer.split(b'\n', 1)
                if line.decode(errors='replace').startswith(prefix):
                    return line.decode().strip()
            left = deadline - time.monotonic()
            ready, _, _ = select.select([self.process.stdout], [], [], max(left, 0))
            chunk = os.read(self.process.stdout.fileno(), 65536) if ready else b''
            if not chunk:
                raise AssertionError(f'pid {self.process.pid}: no line starting {prefix!r} within {timeout} s '
                                     f'(or it ended); last output {self.buffer[-500:]!r}')
            self.buffer += chunk

    def until_end(self, timeout: float) -> bool:
        """Reads what the child still writes until it ends (a child whose pipe is full would
        wait in its exit); whether it ended within ``timeout``."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            ready, _, _ = select.select([self.process.stdout], [], [], left)
            chunk = os.read(self.process.stdout.fileno(), 65536) if ready else b''
            if ready and not chunk:
                self.process.wait(timeout=max(left, 0.1))
                return True
            self.buffer += chunk
        return False


def end_peer(lines: Lines, timeout: float = 30.0) -> None:
    """Waits for a peer told to end (it ends without its DDS teardown); one that does not
    is killed and fails the test, with its Python stacks (SIGUSR1)."""
    if lines.until_end(timeout):
        return
    os.kill(lines.process.pid, signal.SIGUSR1)
    lines.until_end(2.0)
    lines.process.kill()
    lines.process.wait(timeout=10)
    raise AssertionError(f'dds_loss_peer pid {lines.process.pid} did not end within {timeout} s and was killed; '
                         f'its last output: {lines.buffer[-4000:].decode(errors="replace")}')


def shared_memory_problem() -> str | None:
    """Why Fast DDS cannot use its shared-memory transport here, or None: the overflow
    this test provokes is that transport's queue (512 messages); over UDP it does not
    happen, and the control arm would fail for a reason the test did not mean."""
    shm = Path('/dev/shm')
    if not shm.is_dir() or not os.access(shm, os.W_OK):
        return '/dev/shm is missing or not writable'
    free = os.statvfs(shm).f_bavail * os.statvfs(shm).f_frsize
    if free < 64 * 2**20:
        return f'/dev/shm has {free / 2**20:.0f} MiB free; Fast DDS segments need about 64 MiB'
    return None


def recovery_times(env, processes, topic: str, bursts: int = 4, size: int = 800) -> list[float]:
    """Seconds from the first to the last message of each burst, at a reader that was
    stopped while the burst was sent: its shared-memory queue (512 messages) overflowed,
    and the rest comes only once the writer's heartbeat lets it ask for them."""
    reader = processes.start([sys.executable, PEER, 'reader', str(size), topic], env, stdin=subprocess.PIPE)
    writer = processes.start([sys.executable, PEER, 'writer', str(size), topic], env, stdin=subprocess.PIPE)
    reader_lines, writer_lines = Lines(reader), Lines(writer)
    assert reader_lines.next('matched') and writer_lines.next('matched')
    segments = [path for path in Path('/dev/shm').glob('fastrtps_*') if not path.name.startswith('fastrtps_port')]
    assert segments, 'Fast DDS made no shared-memory segment: the two peers do not talk over shared memory'
    time.sleep(0.5)  # both sides have matched each other
    times = []
    for burst in range(1, bursts + 1):
        os.kill(reader.pid, signal.SIGSTOP)
        writer.stdin.write('go\n')
        writer.stdin.flush()
        assert writer_lines.next('sent') == f'sent {burst * size}'
        os.kill(reader.pid, signal.SIGCONT)
        count, seconds = reader_lines.next('complete').split()[1:]
        assert int(count) == burst * size
        assert writer_lines.next('acked') == f'acked {burst * size} True'
        times.append(float(seconds))
    writer.stdin.close()  # its loop ends
    reader.send_signal(signal.SIGINT)
    for lines in (writer_lines, reader_lines):
        end_peer(lines)
    return times


def test_a_lost_sample_comes_back_within_the_heartbeat(ros_env, processes):
    problem = shared_memory_problem()
    assert problem is None, f'this test needs Fast DDS shared memory, which this machine lacks: {problem}'
    # each arm's choice alone decides: a profiles file set where the tests run would be kept
    ros_env = {k: v for k, v in ros_env.items() if k != FASTDDS_PROFILES_FILE_VARIABLE}
    with_profile = recovery_times({**ros_env, 'FLEET_DDS_PROFILE': 'fleet'}, processes, '/dds_loss_fleet')
    assert max(with_profile) < 1.0, with_profile  # measured here: 0.07-0.1 s
    # the control: on Fast DDS's defaults the same bursts wait for its next heartbeat (every
    # 3 s). Its timer is not restarted by a burst, so one can come just before it (0.15 s
    # seen); in 4 bursts, one waits for seconds (measured here: 3-6 s, most).
    defaults = recovery_times({**ros_env, 'FLEET_DDS_PROFILE': 'fastdds'}, processes, '/dds_loss_fastdds')
    assert max(defaults) > 2.0, defaults


def test_a_peer_that_does_not_end_is_killed_and_fails_the_test_with_its_stacks(ros_env, processes):
    stuck = processes.start([sys.executable, '-c', 'import faulthandler, signal, time\n'
                             'faulthandler.register(signal.SIGUSR1)\nprint("up", flush=True)\ntime.sleep(120)'], ros_env)
    lines = Lines(stuck)
    assert lines.next('up')
    # its stacks: faulthandler's dump of the line it sleeps on
    shown = rf'(?s)pid {stuck.pid} did not end within 0.5 s and was killed.*Current thread.*line 4 in <module>'
    with pytest.raises(AssertionError, match=shown):
        end_peer(lines, timeout=0.5)
    assert stuck.returncode == -signal.SIGKILL
    ended = processes.start([sys.executable, '-c', 'print("bye")'], ros_env)
    end_peer(Lines(ended), timeout=30)  # one that ends passes
    assert ended.returncode == 0


def test_only_half_made_port_segments_past_their_age_are_removed(tmp_path):
    """A port segment whose state word is not "initialized" 10 s after it was written is
    removed (with its mutex); made ones, young ones and lock files stay."""
    import os

    from fleet_common.dds_profile import HALF_MADE_AGE, SEGMENT_INITIALIZED, remove_half_made_port_segments
    now = time.time()

    def segment(name: str, state: int, age: float):
        path = tmp_path / name
        path.write_bytes(state.to_bytes(4, 'little') + bytes(60))
        os.utime(path, (now - age, now - age))
        return path

    made = segment('fastrtps_port7001', SEGMENT_INITIALIZED, 3600.0)
    half_made = segment('fastrtps_port7005', 0, HALF_MADE_AGE + 1.0)
    (tmp_path / 'sem.fastrtps_port7005_mutex').write_bytes(bytes(32))
    young = segment('fastrtps_port7009', 0, 1.0)
    lock = segment('fastrtps_port7001_el', 0, 3600.0)
    assert remove_half_made_port_segments(tmp_path, now) == ['fastrtps_port7005']
    assert not half_made.exists() and not (tmp_path / 'sem.fastrtps_port7005_mutex').exists()
    assert made.exists() and young.exists() and lock.exists()
    assert remove_half_made_port_segments(tmp_path, now + HALF_MADE_AGE) == ['fastrtps_port7009']
