"""Who may publish on the fleet's input topics, and who else does (a shared ROS graph).

Every topic a fleet node reads has an expected set of publishers, the fleet's own nodes:
a vehicle's odometry its dynamics node, its command its controller, its reference and
``/clock`` the planner, ``/fleet/start`` and ``/fleet/ack`` the orchestrators' monitors,
``/fleet/ready`` any of them (the display node too). Another node publishing there (a
stranger on the same domain, or a user's node by mistake) is found from the graph (the
publishers' node names, as discovery reports them), unless ``fleet run
--allow-publisher NODE`` admits it. What this cannot see: a process that takes a fleet node's own name and namespace.
The run's monitor watches every input topic; each fleet node watches those it reads
(``graph_watch.watch_own_inputs``), as DDS introduces each participant to a stranger on its own.

A writer's node name comes in a sample of its participant (``ros_discovery_info``), apart
from the writer itself; when that sample is lost, a participant on Fast DDS's defaults
sends it again only at its next heartbeat, 3-6 s later, and a plain DDS application never
sends one. So the run's monitor, which knows the process id of every node process it
started, judges a writer left unnamed for ``UNNAMED_GRACE`` by the process id in its GID
(``writer_pid_bits``): one from no process of the fleet is foreign, named by its GID. Not
in a run that admits a node (which cannot be told from a stranger before its name comes)
nor in a run split over hosts (``--only``: the other hosts' process ids are not known).
A node's watch, which knows no process ids, reports such a writer on /diagnostics
(``unnamed_publisher``, WARN, the value ``writers``: "GID on TOPIC, ...") for the monitor to
judge, as the monitor may meet the writer later than the node does.
"""
from __future__ import annotations

import time
from typing import Callable, Iterable, Sequence

MONITOR = '/fleet_monitor'
UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'  # what rmw reports before a writer's node is discovered
# a node name normally follows its writer within about 0.1 s (docs/failure-behaviour.md)
UNNAMED_GRACE = 0.3


def expected_publishers(vehicles: Iterable[str]) -> dict[str, set[str]]:
    """Fully qualified node names allowed to publish on each input topic of the fleet."""
    vehicles = list(vehicles)
    expected: dict[str, set[str]] = {}
    for v in vehicles:
        expected[f'/{v}/odom'] = expected[f'/{v}/odom_throttle'] = {f'/{v}/dynamics'}
        expected[f'/{v}/cmd_wrench'] = {f'/{v}/controller'}
        expected[f'/{v}/reference_pose'] = {'/planner'}
    expected['/clock'] = {'/planner'}
    expected['/fleet/start'] = expected['/fleet/ack'] = {MONITOR}
    expected['/fleet/ready'] = ({MONITOR, '/planner', '/display'} | {f'/{v}/dynamics' for v in vehicles}
                                | {f'/{v}/controller' for v in vehicles})
    return expected


def expected_on_inputs(topics: Iterable[str]) -> dict[str, set[str]]:
    """The expected publishers of those of ``topics`` (a node's own subscriptions) that are
    input topics of the fleet; the vehicles are the namespaces the topics name."""
    topics = set(topics)
    vehicles = {t.split('/')[1] for t in topics if t.count('/') == 2 and not t.startswith('/fleet/')}
    return {t: names for t, names in expected_publishers(sorted(vehicles)).items() if t in topics}


def publishers_text(found: Iterable[tuple[str, str]]) -> str:
    """(topic, node) pairs as the run's output and /diagnostics name them: "NODE on TOPIC, ..."."""
    return ', '.join(f'{node} on {topic}' for topic, node in found)


def writers_text(writers: Iterable[tuple[str, bytes]]) -> str:
    """(topic, GID) pairs as a node reports unnamed writers: "GID on TOPIC, ..." (GID in hex)."""
    return ', '.join(f'{gid.hex()} on {topic}' for topic, gid in writers)


def parse_writers(text: str) -> list[tuple[str, bytes]]:
    """The (topic, GID) pairs of a ``writers_text``; a malformed item is left out."""
    writers = []
    for item in text.split(', '):
        gid, on, topic = item.partition(' on ')
        try:
            if on and topic.startswith('/') and len(gid) == 32:
                writers.append((topic, bytes.fromhex(gid)))
        except ValueError:
            continue
    return writers


def intrusion_text(named: str) -> str:
    """How the run's output names foreign publishers ("NODE on TOPIC, ...")."""
    return (f'foreign publisher(s) on the fleet\'s input topics: {named} (admit an intended one with '
            f'--allow-publisher NODE)')


def qualified(namespace: str, name: str) -> str:
    return f'{namespace.rstrip("/")}/{name}'


def writer_pid_bits(gid: Sequence[int]) -> int:
    """The low 16 bits of the id of the process that made the writer: Fast DDS puts them in
    bytes 4-5 of a participant's GUID prefix, little-endian (bytes 6-7 are random)."""
    return gid[4] | gid[5] << 8


def unnamed_writer(gid: Sequence[int]) -> str:
    """How a writer whose node is not known is named: by its GID (its participant's prefix first)."""
    return f'unnamed node (writer {bytes(gid).hex()})'


class PublisherWatch:
    """Looks at the fleet's input topics again and again: a topic's publishers are read
    by name only when their count differs from the last count found all expected (the
    cheap look, a graph count, is what each pass costs)."""

    def __init__(self, expected: dict[str, set[str]], allowed: Iterable[str] = (),
                 fleet_writer: Callable[[bytes], bool] | None = None, unnamed_grace: float = UNNAMED_GRACE) -> None:
        """``fleet_writer(gid)``: whether a writer is of a fleet process; without it (or with
        a node admitted) a writer whose node is not known is not judged."""
        self.expected = expected
        self.admitted = {name if name.startswith('/') else f'/{name}' for name in allowed}
        self.fleet_writer = None if self.admitted else fleet_writer
        self.unnamed_grace = unnamed_grace
        self.clean_counts: dict[str, int] = {}
        self.unnamed_since: dict[tuple[str, bytes], float] = {}  # (topic, GID) -> first seen unnamed
        self.long_unnamed: list[tuple[str, bytes]] = []  # unnamed for the grace at the last look, judged or not

    def foreign_publishers(self, node, now: float | None = None) -> list[tuple[str, str]]:
        """(topic, node) for every publisher ``node``'s graph shows on an input topic that
        is neither expected there nor admitted (names with or without the leading /), and
        for each writer unnamed for ``unnamed_grace`` that is not a fleet process's."""
        now = time.monotonic() if now is None else now
        found, unnamed_since, long_unnamed = [], {}, []
        for topic, names in self.expected.items():
            count = node.count_publishers(topic)
            if self.clean_counts.get(topic) == count:
                continue
            infos = node.get_publishers_info_by_topic(topic)
            strangers = [qualified(i.node_namespace, i.node_name) for i in infos if i.node_name != UNKNOWN_NODE]
            strangers = [p for p in strangers if p not in names and p not in self.admitted]
            found += [(topic, p) for p in strangers]
            unnamed = [bytes(i.endpoint_gid) for i in infos if i.node_name == UNKNOWN_NODE]
            for gid in unnamed:
                since = unnamed_since[topic, gid] = self.unnamed_since.get((topic, gid), now)
                if now - since >= self.unnamed_grace:
                    long_unnamed.append((topic, gid))
                    if self.fleet_writer and not self.fleet_writer(gid):
                        found.append((topic, unnamed_writer(gid)))
            if not strangers and not unnamed and len(infos) == count:
                self.clean_counts[topic] = count
        self.unnamed_since, self.long_unnamed = unnamed_since, sorted(long_unnamed)
        return sorted(set(found))
