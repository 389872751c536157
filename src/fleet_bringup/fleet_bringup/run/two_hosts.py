"""Two hosts on one machine: two network namespaces joined by a veth pair, for the
tests and the bench of a fleet split over hosts (``fleet run --only``).

Each namespace holds only its loopback and its end of the pair, so DDS in it can reach
nothing but the other namespace; the processes get UDP-only Fast DDS transports (no
shared memory, which would bypass the link), subnet discovery and the other side as
their static peer, as two real hosts would be set up (docs/multi-host.md). Packet loss
on the link is made with ``tc`` alone: an htb root qdisc whose classic-BPF filter sends
a random share of the IP packets to a class that drops every packet (a tbf smaller
than any packet), since this kernel has neither netem nor nftables' tools. Needs root
and iproute2 (``ip``, ``tc``).
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

SUBNET_PREFIX = '10.77.0.'
NETMASK_BITS = 30
# classic BPF (SKF_AD_RANDOM ancillary load, one compare): a random 32-bit number below
# the threshold (jge fails) classifies the packet as 1:2 (dropped), else 1:1 (sent)
_LOAD_RANDOM = '32 0 0 4294963256'  # ld #rand
_PASS_CLASS, _DROP_CLASS = 0x10001, 0x10002


class NamespacesUnavailable(RuntimeError):
    pass


@dataclass(frozen=True)
class Host:
    namespace: str
    device: str
    address: str

    def command(self, args: list[str]) -> list[str]:
        """``args`` run inside this host's namespace (``ip netns exec`` execs them: the
        PID is theirs)."""
        return ['ip', 'netns', 'exec', self.namespace, *map(str, args)]

    def environment(self, base: dict[str, str], peer: 'Host') -> dict[str, str]:
        """DDS as on a host of its own: UDP only, subnet discovery, ``peer`` as static peer."""
        return {**base, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET', 'ROS_STATIC_PEERS': peer.address,
                'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}


def _run(args: list[str]) -> None:
    result = subprocess.run(args, capture_output=True, text=True)
    if result.returncode != 0:
        raise NamespacesUnavailable(f'{" ".join(args)}: {result.stderr.strip() or result.returncode}')


def unavailable_reason() -> str | None:
    """Why namespaces cannot be made here, or None."""
    if os.geteuid() != 0:
        return 'creating network namespaces needs root'
    missing = [tool for tool in ('ip', 'tc') if shutil.which(tool) is None]
    return f'iproute2 missing: {missing}' if missing else None


LINK_UP_TIMEOUT = 10.0  # s


def wait_until_up(host: Host, timeout: float = LINK_UP_TIMEOUT) -> None:
    """Until the kernel reports ``host``'s end of the pair up with its carrier: a DDS
    participant opens its sockets per interface once, when it is created, and a `fleet
    run` started the moment the pair came up sometimes had none on it (docs/multi-host.md)."""
    deadline = time.monotonic() + timeout
    while True:
        result = subprocess.run(['ip', '-n', host.namespace, '-j', 'link', 'show', 'dev', host.device],
                                capture_output=True, text=True)
        link = json.loads(result.stdout)[0] if result.returncode == 0 and result.stdout.strip() else {}
        if link.get('operstate') == 'UP' and 'LOWER_UP' in link.get('flags', []):
            return
        if time.monotonic() > deadline:
            raise NamespacesUnavailable(f'{host.device} in {host.namespace}: not up after {timeout} s ({link})')
        time.sleep(0.01)


class TwoHosts:
    """``with TwoHosts() as (a, b):`` creates the namespaces and the link, and removes
    both (the pair goes with its namespaces) on every way out."""

    def __init__(self, tag: str | None = None) -> None:
        tag = tag or str(os.getpid())
        self.a = Host(f'fleet-a-{tag}', f'fla{tag}'[:15], f'{SUBNET_PREFIX}1')
        self.b = Host(f'fleet-b-{tag}', f'flb{tag}'[:15], f'{SUBNET_PREFIX}2')
        self.made: list[str] = []

    def __enter__(self) -> tuple[Host, Host]:
        reason = unavailable_reason()
        if reason:
            raise NamespacesUnavailable(reason)
        try:
            for host in (self.a, self.b):
                _run(['ip', 'netns', 'add', host.namespace])
                self.made.append(host.namespace)
            _run(['ip', 'link', 'add', self.a.device, 'netns', self.a.namespace, 'type', 'veth',
                  'peer', 'name', self.b.device, 'netns', self.b.namespace])
            for host in (self.a, self.b):
                ns = ['ip', '-n', host.namespace]
                _run([*ns, 'addr', 'add', f'{host.address}/{NETMASK_BITS}', 'dev', host.device])
                _run([*ns, 'link', 'set', host.device, 'up'])
                _run([*ns, 'link', 'set', 'lo', 'up'])
            for host in (self.a, self.b):
                wait_until_up(host)
        except BaseException:
            self.close()
            raise
        return self.a, self.b

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for namespace in reversed(self.made):
            subprocess.run(['ip', 'netns', 'del', namespace], capture_output=True)
        self.made.clear()

    def set_loss(self, fraction: float) -> None:
        """Drop ``fraction`` of the IP packets each side sends on the link, at random
        (0: no loss filter)."""
        if not 0.0 <= fraction < 1.0:
            raise ValueError(f'loss fraction: expected a value in [0, 1), got {fraction!r}')
        threshold = round(fraction * 2 ** 32)
        program = f'4,{_LOAD_RANDOM},53 0 1 {threshold},6 0 0 {_PASS_CLASS},6 0 0 {_DROP_CLASS}'
        for host in (self.a, self.b):
            tc = ['ip', 'netns', 'exec', host.namespace, 'tc']
            subprocess.run([*tc, 'qdisc', 'del', 'dev', host.device, 'root'], capture_output=True)
            if fraction == 0.0:
                continue
            _run([*tc, 'qdisc', 'add', 'dev', host.device, 'root', 'handle', '1:', 'htb', 'default', '1',
                  'r2q', '100000'])
            for minor in (1, 2):
                _run([*tc, 'class', 'add', 'dev', host.device, 'parent', '1:', 'classid', f'1:{minor}', 'htb',
                      'rate', '10gbit'])
            _run([*tc, 'qdisc', 'add', 'dev', host.device, 'parent', '1:2', 'handle', '20:', 'tbf', 'rate',
                  '1kbit', 'burst', '10', 'limit', '10'])
            _run([*tc, 'filter', 'add', 'dev', host.device, 'parent', '1:', 'protocol', 'ip', 'prio', '1', 'bpf',
                  'bytecode', program, 'classid', '1:1'])

    def dropped_packets(self) -> int:
        """Packets the loss filter dropped so far, both sides (the dropping tbf's count;
        htb counts its child's drops again)."""
        total = 0
        for host in (self.a, self.b):
            result = subprocess.run(['ip', 'netns', 'exec', host.namespace, 'tc', '-s', 'qdisc', 'show', 'dev',
                                     host.device], capture_output=True, text=True)
            kind = None
            for line in result.stdout.splitlines():
                if line.startswith('qdisc '):
                    kind = line.split()[1]
                elif kind == 'tbf' and 'dropped' in line:
                    total += int(line.split('dropped')[1].split(',')[0])
        return total

    def cut(self) -> None:
        """Take the link down on both sides: nothing passes any more."""
        for host in (self.a, self.b):
            _run(['ip', '-n', host.namespace, 'link', 'set', host.device, 'down'])


SPLIT = ('planner,uav0,uav1', 'uav2,uav3')  # the paper formation's two `--only` sets
# split runs fly without the display node (docs/multi-host.md: with it, discovery over the
# pair and the first side's monitor fell behind more often on this 2-core VM)
NO_DISPLAY = ('--display-rate', '0')


def split_fleet_run(duration: float, out: Path, domain: int, link: TwoHosts | None = None,
                    loss: float = 0.0, timeout: float = 600.0) -> list[dict]:
    """The paper formation split over two ``fleet run --only`` (``SPLIT``), in ``out/a``
    and ``out/b``: on this host (shared memory and loopback), or with ``link`` one on
    each side of it over UDP, ``loss`` of the packets dropped. Returns each side's
    metrics.json; a side that fails raises, and no process outlives the call."""
    fleet = str(Path(sys.executable).parent / 'fleet')
    base = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    if link is not None:
        link.set_loss(loss)
    started: list[subprocess.Popen] = []
    try:
        for side, only in zip('ab', SPLIT):
            args = [fleet, 'run', 'paper_formation', '--duration', str(duration), '--out', str(out / side), '--quiet', '--no-figures',
                    '--domain-id', str(domain), '--only', only, *NO_DISPLAY]
            env = base
            if link is not None:
                host, peer = (link.a, link.b) if side == 'a' else (link.b, link.a)
                args, env = host.command(args), host.environment(base, peer)
            started.append(subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                            text=True))
        outputs = [process.communicate(timeout=timeout)[0] for process in started]
    finally:
        for process in started:
            if process.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(process.pid, signal.SIGINT)
                try:
                    process.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    os.kill(process.pid, signal.SIGKILL)
                    process.wait()
    for side, process, output in zip('ab', started, outputs):
        if process.returncode != 0:
            raise RuntimeError(f'split run, side {side}: exit {process.returncode}\n{output[-3000:]}')
    return [json.loads((out / side / 'metrics.json').read_text()) for side in 'ab']
