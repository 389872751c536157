"""A process's own record of what it publishes, for a bag made without a DDS reader.

A recorded lockstep ``fleet run`` gives each node process a directory
(``FLEET_RECORD_DIR``). Every :class:`~fleet_common.publishers.CountingPublisher` of a
recorded topic then appends each message it sends, as the serialized bytes it sends, to
its process's log; the orchestrator merges the logs into one rosbag2 bag when the run
ends (``fleet_bringup.record.bag_recorder``). A realtime run logs the controller states: the
monitor reads them best effort, and takes those it lost from the logs
(``fleet_bringup.run.monitor.FleetMonitor.complete_from_logs``). A bag recorder reading over DDS cost each writer
a reliable reader's bookkeeping per sample and the orchestrator a delivery per message
(recording raised the fleet's CPU per simulated second by about half); an append here
is a copy into memory.

The log is a memory-mapped file: what a process has written survives its being killed
(SIGKILL included), since the pages belong to the kernel's page cache, not the process.
Layout: the 8-byte magic, the writer's ``CLOCK_MONOTONIC`` start time (int64 ns: the
order of a node and its restarted successor), then records of
``uint32 length, uint32 topic index, payload``, length 0 ending the log. A record's
length is written last, so a record cut short by a kill is never read. Topic index
``0xFFFFFFFF`` declares a topic: its payload is ``name\\0type``, and the n-th
declaration is topic index n. Pure Python, no rclpy.
"""
from __future__ import annotations

import json
import mmap
import os
import struct
import time
from pathlib import Path
from typing import Iterator

RECORD_DIR_VARIABLE = 'FLEET_RECORD_DIR'
TOPICS_FILE = 'topics.json'  # the recorded topics, written by the orchestrator before any node starts
LOG_SUFFIX = '.publog'
MAGIC = b'FLEETPL1'
HEADER = struct.Struct('<8sq')
RECORD = struct.Struct('<II')
DECLARE = 0xFFFFFFFF
GROWTH = 32 << 20  # bytes the file grows by when full (a dynamics node logs about 0.5 MB per simulated s)


class PublicationLog:
    """Appends ``(topic, serialized message)`` records to ``path``."""

    def __init__(self, path: Path | str, topics: set[str] | None = None) -> None:
        self.path = Path(path)
        self.topics = topics  # None: every topic is recorded
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
        os.ftruncate(self._fd, GROWTH)
        self._map = mmap.mmap(self._fd, GROWTH)
        HEADER.pack_into(self._map, 0, MAGIC, time.monotonic_ns())
        self._end = HEADER.size
        self._declared: dict[str, int] = {}

    def records(self, topic: str) -> bool:
        return self.topics is None or topic in self.topics

    def declare(self, topic: str, msgtype: str) -> int:
        """The index of ``topic`` (of ROS type ``msgtype``, e.g. nav_msgs/msg/Odometry)."""
        if topic not in self._declared:
            self._append(DECLARE, f'{topic}\0{msgtype}'.encode())
            self._declared[topic] = len(self._declared)
        return self._declared[topic]

    def write(self, index: int, data: bytes | bytearray | memoryview) -> None:
        self._append(index, data)

    def _append(self, index: int, data) -> None:
        size = len(data)
        end = self._end + RECORD.size + size
        if end + RECORD.size > len(self._map):  # room for this record and the end mark
            self._grow(end + RECORD.size)
        start = self._end
        self._map[start + RECORD.size:end] = data
        RECORD.pack_into(self._map, start, 0, index)
        self._map[start:start + 4] = struct.pack('<I', size)  # last: a cut-short record stays unread
        self._end = end

    def _grow(self, needed: int) -> None:
        size = len(self._map)
        while size < needed:
            size += GROWTH
        os.ftruncate(self._fd, size)
        self._map.resize(size)

    def close(self) -> None:
        if self._map.closed:
            return
        self._map.close()
        os.ftruncate(self._fd, self._end + RECORD.size)  # the end mark stays: zeros
        os.close(self._fd)


class PublicationLogReader:
    """A log's records, read in place (memory-mapped): ``records()`` gives each whole
    record's topic and where its message lies; ``data`` the message's bytes."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        with open(self.path, 'rb') as handle:
            size = os.fstat(handle.fileno()).st_size
            if size < HEADER.size:
                raise ValueError(f'{self.path}: not a publication log ({size} bytes)')
            self._map = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ)
        if HEADER.unpack_from(self._map, 0)[0] != MAGIC:
            self._map.close()
            raise ValueError(f'{self.path}: not a publication log (no magic number)')
        self.started_ns = HEADER.unpack_from(self._map, 0)[1]  # the writer's CLOCK_MONOTONIC start
        self.topics: list[tuple[str, str]] = []  # (name, type) by topic index

    def records(self) -> Iterator[tuple[str, int, int]]:
        """(topic, offset, size) of each message in the order written; declarations are
        taken in as they come. A writer killed mid-record leaves that record out."""
        data, offset, declared = self._map, HEADER.size, self.topics
        unpack = RECORD.unpack_from
        while offset + RECORD.size <= len(data):
            size, index = unpack(data, offset)
            start, offset = offset + RECORD.size, offset + RECORD.size + size
            if size == 0 or offset > len(data):  # the end mark (no record is empty)
                return
            if index == DECLARE:
                topic, _, msgtype = data[start:offset].decode().partition('\0')
                declared.append((topic, msgtype))
            elif index < len(declared):
                yield declared[index][0], start, size
            else:
                raise ValueError(f'{self.path}: a record of undeclared topic index {index} at byte {start}')

    @property
    def buffer(self) -> mmap.mmap:
        """The whole log, for reading a message in place (at ``offset``)."""
        return self._map

    def data(self, offset: int, size: int) -> bytes:
        return self._map[offset:offset + size]

    def types(self) -> dict[str, str]:
        return dict(self.topics)

    def close(self) -> None:
        self._map.close()


def publication_logs(directory: Path | str) -> list[Path]:
    """The logs in ``directory``, in the order their writers started."""
    def started(path: Path) -> int:
        with open(path, 'rb') as handle:
            head = handle.read(HEADER.size)
        return HEADER.unpack(head)[1] if len(head) == HEADER.size else -1  # unreadable: PublicationLogReader says why
    return sorted(Path(directory).glob(f'*{LOG_SUFFIX}'), key=started)


def write_recorded_topics(directory: Path, topics: list[str]) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    (directory / TOPICS_FILE).write_text(json.dumps(sorted(topics)))


_PROCESS_LOG: list[PublicationLog | None] = []


def process_log() -> PublicationLog | None:
    """This process's log when ``FLEET_RECORD_DIR`` names a directory, else None (opened
    on first use, one per process, closed at exit)."""
    if not _PROCESS_LOG:
        directory = os.environ.get(RECORD_DIR_VARIABLE)
        log = None
        if directory:
            topics_file = Path(directory) / TOPICS_FILE
            topics = set(json.loads(topics_file.read_text())) if topics_file.exists() else None
            log = PublicationLog(Path(directory) / f'{os.getpid()}-{time.monotonic_ns()}{LOG_SUFFIX}', topics)
            import atexit
            atexit.register(log.close)
        _PROCESS_LOG.append(log)
    return _PROCESS_LOG[0]
