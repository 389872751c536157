"""The fleet's Fast DDS profile, and the shared-memory port segments a killed process can leave half made."""
from __future__ import annotations

import os
import time
from pathlib import Path

from .validation import ConfigError

# Fast DDS settings ROS QoS does not cover (see the file); FLEET_DDS_PROFILE chooses
DDS_PROFILE_VARIABLE = 'FLEET_DDS_PROFILE'
DDS_PROFILES = ('fleet', 'fastdds')  # the fleet's file, or Fast DDS's own defaults
FASTDDS_PROFILES_FILE_VARIABLE = 'FASTRTPS_DEFAULT_PROFILES_FILE'
FLEET_DDS_PROFILE_FILE = Path(__file__).with_name('fastdds_profile.xml')
# the same, and the participant announces itself every 0.1 s: for the process that watches the graph
MONITOR_DDS_PROFILE_FILE = Path(__file__).with_name('fastdds_monitor_profile.xml')


def use_fleet_dds_profile(environ=None, monitor: bool = False) -> str | None:
    """Point Fast DDS at the fleet's XML profile (``fastdds_profile.xml``: a reliable
    writer's heartbeat every 50 ms; with ``monitor``, ``fastdds_monitor_profile.xml``,
    which also announces the participant every 0.1 s) before this process's first
    participant exists; returns the profiles file Fast DDS will read, if any. A profiles
    file the user chose (``FASTRTPS_DEFAULT_PROFILES_FILE`` already set) is kept;
    ``FLEET_DDS_PROFILE=fastdds`` leaves Fast DDS on its defaults (the bench's
    baseline)."""
    environ = os.environ if environ is None else environ
    choice = environ.get(DDS_PROFILE_VARIABLE, 'fleet')
    if choice not in DDS_PROFILES:
        raise ConfigError(f'{DDS_PROFILE_VARIABLE}: expected one of {list(DDS_PROFILES)}, got {choice!r}')
    if choice == 'fleet':
        environ.setdefault(FASTDDS_PROFILES_FILE_VARIABLE,
                           str(MONITOR_DDS_PROFILE_FILE if monitor else FLEET_DDS_PROFILE_FILE))
    return environ.get(FASTDDS_PROFILES_FILE_VARIABLE)


def node_dds_environment(environ: dict[str, str]) -> dict[str, str]:
    """A monitor's environment for the node processes it starts: the nodes' profile in
    place of the monitor's (any other profiles file is theirs too)."""
    if environ.get(FASTDDS_PROFILES_FILE_VARIABLE) == str(MONITOR_DDS_PROFILE_FILE):
        return {**environ, FASTDDS_PROFILES_FILE_VARIABLE: str(FLEET_DDS_PROFILE_FILE)}
    return dict(environ)


SHM_DIRECTORY = Path('/dev/shm')
SEGMENT_INITIALIZED = 2  # the state word boost.interprocess writes first in a segment it has made
HALF_MADE_AGE = 10.0  # s: a segment is made in milliseconds


def remove_half_made_port_segments(directory: Path = SHM_DIRECTORY, now: float | None = None) -> list[str]:
    """Delete Fast DDS shared-memory port segments (``fastrtps_port<N>``) that were left
    half made (their state word not "initialized" ``HALF_MADE_AGE`` seconds after they were
    written): a process killed while making one. Fast DDS waits on such a segment without a
    timeout, so every later participant given that port hangs (measured: a whole fleet's
    start-up failing, nodes never discovered, until the file was removed; Fast DDS's own
    ``fastdds shm clean`` leaves it). Returns the names removed."""
    now = time.time() if now is None else now
    removed = []
    for path in directory.glob('fastrtps_port*'):
        if path.name.endswith('_el'):
            continue
        try:
            with path.open('rb') as segment:
                state = int.from_bytes(segment.read(4), 'little')
            if state == SEGMENT_INITIALIZED or now - path.stat().st_mtime < HALF_MADE_AGE:
                continue
            path.unlink()
        except OSError:  # gone meanwhile, or not ours to read
            continue
        (directory / f'sem.{path.name}_mutex').unlink(missing_ok=True)
        removed.append(path.name)
    return removed
