"""How well a realtime loop keeps time: the interval between its runs against its
period, and the age of the input it acted on (its receive time minus the input's
stamp, the sender's wall clock).

Each realtime node keeps one :class:`LoopTiming` per loop in ``LOOP_TIMING``; they are
logged as one ``fleet-timing {json}`` line at shutdown (``node_main.run_nodes``), and
``fleet run`` puts them in metrics.json (``run.loop_timing``). Each loop's summary also
holds its process's garbage-collector pauses (:class:`GcPauses`, ``gc``): a collection
holds every thread of the process, the loops' included. Pure: no rclpy.
"""
from __future__ import annotations

import gc
import json
import time

import numpy as np

DEADLINE_FACTOR = 1.5  # an interval longer than this many periods is a missed deadline
CAPACITY = 1 << 18  # samples kept per series (9 minutes at 500 Hz); later ones are counted, not kept
TIMING_LOG_PREFIX = 'fleet-timing '


class LoopTiming:
    def __init__(self, period_s: float) -> None:
        if not period_s > 0.0:
            raise ValueError(f'period_s: must be > 0, got {period_s!r}')
        self.period_s = period_s
        self.intervals = np.empty(CAPACITY)
        self.ages = np.empty(CAPACITY)
        self.runs = self.aged = self.misses = 0
        self.last_run: float | None = None

    def ran(self, now_s: float) -> None:
        """The loop ran at ``now_s`` (a monotonic clock)."""
        if self.last_run is not None:
            interval = now_s - self.last_run
            if self.runs - 1 < CAPACITY:
                self.intervals[self.runs - 1] = interval
            self.misses += interval > DEADLINE_FACTOR * self.period_s
        self.last_run = now_s
        self.runs += 1

    def used(self, age_s: float) -> None:
        """The input acted on was ``age_s`` old."""
        if self.aged < CAPACITY:
            self.ages[self.aged] = age_s
        self.aged += 1

    def summary(self) -> dict:
        """Milliseconds: interval and input age p50 / p99 / max, and the missed deadlines."""
        def stats(values: np.ndarray) -> dict | None:
            if values.size == 0:
                return None
            p50, p99 = np.percentile(values, [50.0, 99.0]) * 1e3
            return {'p50': round(float(p50), 3), 'p99': round(float(p99), 3),
                    'max': round(float(values.max()) * 1e3, 3)}
        return {'period_ms': self.period_s * 1e3, 'runs': self.runs,
                'interval_ms': stats(self.intervals[:min(max(self.runs - 1, 0), CAPACITY)]),
                'deadline_misses': int(self.misses), 'input_age_ms': stats(self.ages[:min(self.aged, CAPACITY)])}


class GcPauses:
    """The collections of Python's garbage collector in this process while ``watching``
    (``gc.callbacks``): how many, the longest and their sum, by generation."""

    def __init__(self) -> None:
        self.collections = [0, 0, 0]
        self.max_s = [0.0, 0.0, 0.0]
        self.total_s = [0.0, 0.0, 0.0]
        self._started: float | None = None
        self.watching = False

    def watch(self) -> None:
        if not self.watching:
            gc.callbacks.append(self._on_phase)
            self.watching = True

    def unwatch(self) -> None:
        if self.watching:
            gc.callbacks.remove(self._on_phase)
            self.watching = False

    def _on_phase(self, phase: str, info: dict) -> None:
        if phase == 'start':
            self._started = time.perf_counter()
        elif self._started is not None:
            self.add(info['generation'], time.perf_counter() - self._started)
            self._started = None

    def add(self, generation: int, seconds: float) -> None:
        self.collections[generation] += 1
        self.max_s[generation] = max(self.max_s[generation], seconds)
        self.total_s[generation] += seconds

    def summary(self) -> dict:
        """Per generation: collections, and the longest and total pause in milliseconds."""
        return {f'gen{g}': {'collections': self.collections[g], 'max_ms': round(self.max_s[g] * 1e3, 3),
                            'total_ms': round(self.total_s[g] * 1e3, 3)} for g in range(3)}


LOOP_TIMING: dict[str, LoopTiming] = {}  # this process's realtime loops, by node and loop
GC_PAUSES = GcPauses()  # this process's, watched from its first realtime loop on


def loop_timing(name: str, period_s: float) -> LoopTiming:
    """The process-wide :class:`LoopTiming` named ``name`` (made on first use)."""
    if name not in LOOP_TIMING:
        LOOP_TIMING[name] = LoopTiming(period_s)
        GC_PAUSES.watch()
    return LOOP_TIMING[name]


def timing_log_line() -> str | None:
    """The ``fleet-timing`` line of this process's loops, None if it has none."""
    if not LOOP_TIMING:
        return None
    pauses = GC_PAUSES.summary()
    return TIMING_LOG_PREFIX + json.dumps({name: {**t.summary(), 'gc': pauses} for name, t in sorted(LOOP_TIMING.items())})


def timing_from_log(text: str) -> dict[str, dict]:
    """Every loop's summary a node log holds (its ``fleet-timing`` lines)."""
    found: dict[str, dict] = {}
    for line in text.splitlines():
        if line.startswith(TIMING_LOG_PREFIX):
            found.update(json.loads(line[len(TIMING_LOG_PREFIX):]))
    return found
