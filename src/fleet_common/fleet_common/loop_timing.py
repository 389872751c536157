"""How well a realtime loop keeps time: the interval between its runs against its
period, and the age of the input it acted on (its receive time minus the input's
stamp, the sender's wall clock).

Each realtime node keeps one :class:`LoopTiming` per loop in ``LOOP_TIMING``; they are
logged as one ``fleet-timing {json}`` line at shutdown (``ros_common.run_nodes``), and
``fleet run`` puts them in metrics.json (``run.loop_timing``). Pure: no rclpy.
"""
from __future__ import annotations

import json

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
        self.physics: 'PhysicsClock | None' = None  # a dynamics loop's catch-up, reported with it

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
        summary = {'period_ms': self.period_s * 1e3, 'runs': self.runs,
                   'interval_ms': stats(self.intervals[:min(max(self.runs - 1, 0), CAPACITY)]),
                   'deadline_misses': int(self.misses), 'input_age_ms': stats(self.ages[:min(self.aged, CAPACITY)])}
        if self.physics is not None:
            summary['physics'] = self.physics.summary()
        return summary


class PhysicsClock:
    """Realtime physics that keeps up with the wall clock: a timer run late integrates
    every sample period that elapsed since the last one (the vehicle flies on through a
    host's hiccup, under the input it holds), at most ``max_steps`` at once; time beyond
    that is skipped and counted (``skipped_s``), so one long stop cannot make the node
    spend seconds catching up."""

    def __init__(self, sample_time_ns: int, max_steps: int) -> None:
        if sample_time_ns <= 0 or max_steps < 1:
            raise ValueError(f'PhysicsClock: sample_time_ns > 0 and max_steps >= 1, got {sample_time_ns!r}, '
                             f'{max_steps!r}')
        self.sample_time_ns = sample_time_ns
        self.max_steps = max_steps
        self.reached_ns: int | None = None  # the wall time the physics has integrated to
        self.steps = self.late_runs = 0
        self.skipped_ns = 0

    def due(self, now_ns: int) -> int:
        """Sample periods to integrate now (0: none has elapsed yet); the first call
        starts the clock with one."""
        if self.reached_ns is None:
            self.reached_ns = now_ns - self.sample_time_ns
        steps = (now_ns - self.reached_ns) // self.sample_time_ns
        if steps > self.max_steps:
            self.skipped_ns += (steps - self.max_steps) * self.sample_time_ns
            self.reached_ns += (steps - self.max_steps) * self.sample_time_ns
            steps = self.max_steps
        steps = max(int(steps), 0)
        self.reached_ns += steps * self.sample_time_ns
        self.steps += steps
        self.late_runs += steps > 1
        return steps

    def summary(self) -> dict:
        return {'steps': self.steps, 'late_runs': self.late_runs, 'skipped_s': self.skipped_ns * 1e-9}


def elapsed_periods(stamp_ns: int, last_ns: int | None, period_ns: int, max_periods: int) -> int:
    """Sample periods between two accepted samples' stamps, rounded, from 1 to
    ``max_periods``: how many steps a realtime controller's discrete filters and
    fractional memory advance on this sample (the missed ones under the measurement it
    holds), so their time stays the vehicle's."""
    if last_ns is None:
        return 1
    return min(max(round((stamp_ns - last_ns) / period_ns), 1), max_periods)


LOOP_TIMING: dict[str, LoopTiming] = {}  # this process's realtime loops, by node and loop


def loop_timing(name: str, period_s: float) -> LoopTiming:
    """The process-wide :class:`LoopTiming` named ``name`` (made on first use)."""
    if name not in LOOP_TIMING:
        LOOP_TIMING[name] = LoopTiming(period_s)
    return LOOP_TIMING[name]


def timing_log_line() -> str | None:
    """The ``fleet-timing`` line of this process's loops, None if it has none."""
    if not LOOP_TIMING:
        return None
    return TIMING_LOG_PREFIX + json.dumps({name: t.summary() for name, t in sorted(LOOP_TIMING.items())})


def timing_from_log(text: str) -> dict[str, dict]:
    """Every loop's summary a node log holds (its ``fleet-timing`` lines)."""
    found: dict[str, dict] = {}
    for line in text.splitlines():
        if line.startswith(TIMING_LOG_PREFIX):
            found.update(json.loads(line[len(TIMING_LOG_PREFIX):]))
    return found
