"""Bookkeeping of the lockstep protocol, pure so it is tested without ROS.

Protocol (tick k, t_k = k h; planner ticks every M ticks):
* dynamics publishes odom(t_k), waits for cmd(t_k), integrates to t_k+1, publishes the
  next odom; it stops after the last tick of the run;
* a controller answers odom(t_k) with cmd(t_k) once it holds the reference for the
  latest planner tick <= k; on a planner tick that reference is computed from odom(t_k)
  of every vehicle, which is the fleet-wide barrier;
* the planner waits for odom(t_k) of every vehicle on planner ticks, publishes every
  reference stamped t_k and /clock = t_k.
Every message is keyed by its stamp, so duplicates are recognised: a repeated odom is
answered by repeating the answer (this is how a lost or unmatched message is recovered
by the periodic resend), never by stepping twice.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .timing import SimClock
from .validation import ConfigError


@dataclass
class DynamicsLockstep:
    clock: SimClock
    ticks: int  # ticks to run; 0 means unbounded
    tick: int = 0
    finished: bool = False

    def on_command(self, stamp_ns: int) -> str:
        """'advance' (command for the current tick), 'old' (duplicate) or 'unexpected'."""
        tick = self.clock.tick_of(stamp_ns)
        if tick is None or tick > self.tick or self.finished:
            return 'unexpected'
        return 'advance' if tick == self.tick else 'old'

    def advanced(self) -> None:
        self.tick += 1
        if self.ticks and self.tick >= self.ticks:
            self.finished = True


@dataclass
class ControllerLockstep:
    clock: SimClock
    references: dict[int, Any] = field(default_factory=dict)  # planner tick -> reference
    pending: tuple[int, Any] | None = None  # (tick, measurement) waiting for its reference
    last_tick: int = -1
    last_answer: Any = None

    def on_odometry(self, stamp_ns: int, measurement: Any) -> str:
        """'step', 'wait' (reference not here yet), 'repeat' (duplicate) or 'unexpected'."""
        tick = self.clock.tick_of(stamp_ns)
        if tick is None or tick < self.last_tick:
            return 'unexpected'
        if tick == self.last_tick:
            return 'repeat'
        if self.last_tick >= 0 and tick > self.last_tick + 1:
            return 'unexpected'  # the dynamics cannot be past a tick this controller has not answered
        self.pending = (tick, measurement)
        return 'step' if self.reference_for(tick) is not None else 'wait'

    def on_reference(self, stamp_ns: int, reference: Any) -> str:
        """'stored', 'step' (a waiting odometry can go now) or 'unexpected'."""
        tick = self.clock.tick_of(stamp_ns)
        if tick is None or not self.clock.is_planner_tick(tick):
            return 'unexpected'
        self.references[tick] = reference
        for old in [t for t in self.references if t < tick]:
            del self.references[old]  # only the newest is ever needed again
        if self.pending is not None and self.reference_for(self.pending[0]) is not None:
            return 'step'
        return 'stored'

    def reference_for(self, tick: int) -> Any:
        return self.references.get(self.clock.planner_tick_at_or_before(tick))

    def take(self) -> tuple[int, Any, Any]:
        tick, measurement = self.pending
        self.pending = None
        return tick, measurement, self.reference_for(tick)

    def answered(self, tick: int, answer: Any) -> None:
        self.last_tick, self.last_answer = tick, answer


@dataclass
class PlannerBarrier:
    clock: SimClock
    vehicles: tuple[str, ...]
    ticks: int
    tick: int = 0  # the planner tick being collected
    poses: dict[str, Any] = field(default_factory=dict)
    done: dict[int, Any] = field(default_factory=dict)  # last published outputs

    def on_odometry(self, vehicle: str, stamp_ns: int, pose: Any) -> str:
        """'ready' (all poses for this planner tick), 'collecting', 'repeat', 'ignore'
        (between planner ticks, or long past) or 'unexpected' (off the tick grid, an unknown
        vehicle, or a planner tick this barrier has not reached)."""
        tick = self.clock.tick_of(stamp_ns)
        if tick is None or vehicle not in self.vehicles:
            return 'unexpected'
        if not self.clock.is_planner_tick(tick):
            return 'ignore'
        if tick < self.tick:
            return 'repeat' if tick in self.done else 'ignore'
        if tick > self.tick:
            return 'unexpected'
        self.poses[vehicle] = pose
        return 'ready' if len(self.poses) == len(self.vehicles) else 'collecting'

    def missing(self) -> list[str]:
        return [v for v in self.vehicles if v not in self.poses]

    def published(self, outputs: Any) -> None:
        self.done = {self.tick: outputs}
        self.poses = {}
        self.tick += self.clock.planner_period_ticks

    @property
    def finished(self) -> bool:
        return self.tick >= self.ticks


# Each vehicle's topics sent once a tick. An observer holds a tick only once every one of
# them it reads reliably is in (the recorder: those it records; the monitor: only
# controller_state, which carries the tick's state and command): a reliable reader hands
# samples over in order, so one lost on the way (a shared-memory port overflowing while
# the observer waited for a core) holds its topic back until it is resent, and the
# planner must wait for that: the writer's history still has the sample only while the
# fleet is within observer_lag_ticks. The sparser topics (odom_throttle, reference_pose)
# have a history that spans ten times as many ticks.
PER_TICK_TOPICS = ('odom', 'cmd_wrench', 'controller_state')


def observer_lag_ticks(planner_period_ticks: int, history_depth: int) -> int:
    """How far behind the planner the run's observers may be (ticks): a whole number of
    planner periods within half their readers' history (so none of their messages is
    overwritten before it is read), and at least one period."""
    if planner_period_ticks < 1 or history_depth < 1:
        raise ValueError(f'planner_period_ticks and history_depth must be >= 1, got '
                         f'{planner_period_ticks!r}, {history_depth!r}')
    return max(planner_period_ticks, history_depth // 2 // planner_period_ticks * planner_period_ticks)


def acknowledged_planner_tick(held_ticks: int, planner_period_ticks: int) -> int:
    """The newest planner tick up to which an observer holding ticks ``0 .. held_ticks-1``
    holds everything (-1: not even tick 0): what it acknowledges on ``/fleet/ack``."""
    if held_ticks <= 0:
        return -1
    return (held_ticks - 1) // planner_period_ticks * planner_period_ticks


@dataclass
class ObserverAcks:
    """The acknowledgements of every observer heard on ``/fleet/ack`` (one per ``fleet
    run``: with ``--only`` several), each the newest planner tick up to which it holds
    everything: the planner may run ahead only of the slowest (``held_ns``; -1: none yet),
    so no observer falls further behind than the writers' history."""

    held: dict[str, int] = field(default_factory=dict)

    def update(self, observer: str, held_ns: int) -> None:
        self.held[observer] = max(self.held.get(observer, -1), held_ns)

    @property
    def held_ns(self) -> int:
        return min(self.held.values()) if self.held else -1


def realtime_stamp_verdict(stamp_ns: int, last_ns: int | None, now_ns: int, max_age_ns: int) -> str:
    """Realtime mode: 'ok', 'future' or 'stale' (more than ``max_age_ns`` from this node's
    clock), 'duplicate' or 'out_of_order' (against the last accepted stamp)."""
    if stamp_ns > now_ns + max_age_ns:
        return 'future'
    if stamp_ns < now_ns - max_age_ns:
        return 'stale'
    if last_ns is not None and stamp_ns == last_ns:
        return 'duplicate'
    if last_ns is not None and stamp_ns < last_ns:
        return 'out_of_order'
    return 'ok'


# mean reference spacing, in planner periods, below which two sources send (hold), and
# at or above which one does again (release): one planner's timer averages 1.0
SECOND_SOURCE_SPACING = 0.7
SINGLE_SOURCE_SPACING = 0.9
# how long the spacing stays a single source's before a hold ends: while the planner is
# late or stalled (a loaded host), the second source alone sends at the planner's rate
SINGLE_SOURCE_TIME_NS = 1_000_000_000


@dataclass
class ReferenceGuard:
    """Realtime references of one vehicle: the planner sends one per planner period, each
    stamped with when it takes effect (:class:`ReferenceSchedule`). A stamp out of range or
    not after the last accepted one is rejected (its verdict); references whose stamps,
    those not after the last accepted counted too, are spaced below ``SECOND_SOURCE_SPACING``
    of the period on average over the last ``window`` come from a second publisher, and the
    guard holds (``holding``: the vehicle keeps its position) until the spacing has been the
    planner's again (``SINGLE_SOURCE_SPACING``) for ``release_ns`` of this node's clock.
    Counting the rejected ones catches a second source whatever its stamps: behind the
    planner's (each one rejected) or ahead of them (each of the planner's rejected). The
    release time keeps the hold through a stall of the planner, in which the second source
    alone comes at the planner's rate."""

    planner_period_ns: int
    max_age_ns: int
    window: int = 25
    release_ns: int = SINGLE_SOURCE_TIME_NS
    holding: bool = False
    last_ns: int | None = None
    spacing_ns: float | None = None
    _stamps: deque = field(default_factory=deque)
    _single_since_ns: int | None = None  # holding: when the spacing became a single source's

    def __post_init__(self) -> None:
        for name, least in (('planner_period_ns', 1), ('max_age_ns', 1), ('window', 2), ('release_ns', 0)):
            value = getattr(self, name)
            if not isinstance(value, int) or value < least:
                raise ConfigError(f'{name}: must be an integer of at least {least}, got {value!r}')

    def verdict(self, stamp_ns: int, now_ns: int) -> str:
        """'ok' (use it), 'hold' (a second source: keep position), or why it is rejected
        (:func:`realtime_stamp_verdict`)."""
        verdict = realtime_stamp_verdict(stamp_ns, self.last_ns, now_ns, self.max_age_ns)
        if verdict in ('stale', 'future'):
            return verdict
        if verdict == 'ok':
            self.last_ns = stamp_ns
        stamps = self._stamps
        stamps.append(stamp_ns)
        if len(stamps) > self.window:
            stamps.popleft()
        if len(stamps) == self.window:  # arrival order is not stamp order with two sources
            self.spacing_ns = (max(stamps) - min(stamps)) / (self.window - 1)
            self.holding = self._hold_goes_on(now_ns) if self.holding else \
                self.spacing_ns < SECOND_SOURCE_SPACING * self.planner_period_ns
        return 'hold' if self.holding else verdict

    def _hold_goes_on(self, now_ns: int) -> bool:
        """Holding: False once the spacing has been a single source's for ``release_ns``."""
        if self.spacing_ns < SINGLE_SOURCE_SPACING * self.planner_period_ns:
            self._single_since_ns = None
            return True
        if self._single_since_ns is None:
            self._single_since_ns = now_ns
        if now_ns - self._single_since_ns < self.release_ns:
            return True
        self._single_since_ns = None
        return False


@dataclass
class ReferenceSchedule:
    """Realtime, the planner: the stamp each plan's references take effect at, at least
    ``lead_ns`` after they are sent and on the wall grid of the planner period
    (``period_ns``), one period after the last plan's while that is far enough ahead.
    Every vehicle steps on the wall grid of its sample time, a divisor of the period
    (``fleet_common.timing.WallClockSteps``), so all of them apply a plan at the same step,
    as at a lockstep planner tick: a move of the leader translates the formation rather
    than reshaping it by how long each reference took to arrive."""

    period_ns: int
    lead_ns: int
    last_ns: int | None = None

    def __post_init__(self) -> None:
        for name in ('period_ns', 'lead_ns'):
            value = getattr(self, name)
            if not isinstance(value, int) or value <= 0:
                raise ConfigError(f'{name}: must be a positive integer, got {value!r}')

    def stamp_ns(self, now_ns: int) -> int:
        """The stamp of the plan sent at ``now_ns``."""
        earliest = now_ns + self.lead_ns
        if self.last_ns is not None and self.last_ns + self.period_ns >= earliest:
            stamp = self.last_ns + self.period_ns
        else:  # the first plan, or a late one: the next grid instant far enough ahead
            stamp = -(-earliest // self.period_ns) * self.period_ns
        self.last_ns = stamp
        return stamp


PENDING_REFERENCES = 50  # 1 s of the planner's references at 50 Hz


@dataclass
class ScheduledReferences:
    """Realtime, a vehicle's controller: references accepted but not yet in effect, each
    until the first step stamped at or after its stamp (:class:`ReferenceSchedule`). At
    most ``PENDING_REFERENCES`` wait (a vehicle that stops stepping does not gather the
    planner's references without end): beyond that the oldest goes, superseded anyway."""

    _pending: deque = field(default_factory=lambda: deque(maxlen=PENDING_REFERENCES))

    def add(self, stamp_ns: int, reference) -> None:
        self._pending.append((stamp_ns, reference))

    def clear(self) -> None:
        self._pending.clear()

    def due(self, step_ns: int):
        """The newest reference in effect at the step stamped ``step_ns`` that was not
        handed out before (None: none); those it supersedes are dropped."""
        found = None
        while self._pending and self._pending[0][0] <= step_ns:
            found = self._pending.popleft()[1]
        return found


@dataclass
class BurstMeter:
    """Counts events in a sliding window of wall time: ``hit(now)`` is True while more
    than ``limit`` happened within ``window`` seconds (a flood of repeats, say)."""

    limit: int
    window: float = 1.0
    _times: deque = field(default_factory=deque)

    def hit(self, now: float) -> bool:
        self._times.append(now)
        while self._times and self._times[0] < now - self.window:
            self._times.popleft()
        return len(self._times) > self.limit


@dataclass
class StampSpacing:
    """Mean spacing of the last ``window`` stamps (ns), None until that many arrived: a
    sustained flood shows as a spacing far below the sample time, where a short burst
    of late timer callbacks does not."""

    window: int = 50
    _stamps: deque = field(default_factory=deque)

    def add(self, stamp_ns: int) -> float | None:
        self._stamps.append(stamp_ns)
        if len(self._stamps) > self.window:
            self._stamps.popleft()
        if len(self._stamps) < self.window:
            return None
        return (self._stamps[-1] - self._stamps[0]) / (self.window - 1)


@dataclass
class CommonInstant:
    """Realtime planner: the odometry of planner ticks per vehicle, the last ``depth`` of
    each, so that a plan takes every vehicle at one instant, the newest planner tick all
    fresh vehicles have reached (on-board vehicles stamp on one wall grid). A vehicle
    without a sample of that instant (it lost it, or it runs on a grid of its own) counts
    with its newest. Mixing instants one planner period apart, in a relocation at
    1.5 m/s, puts 3 cm of the motion into the formation's shape."""

    depth: int = 4
    samples: dict[str, deque] = field(default_factory=dict)  # vehicle -> (stamp_ns, received_s, pose)

    def add(self, vehicle: str, stamp_ns: int, received_s: float, pose: Any) -> None:
        kept = self.samples.setdefault(vehicle, deque(maxlen=self.depth))
        kept.append((stamp_ns, received_s, pose))

    def newest(self, vehicle: str) -> tuple[int, float, Any] | None:
        kept = self.samples.get(vehicle)
        return kept[-1] if kept else None

    def take(self, vehicles: list[str], fresh: set[str]) -> dict[str, tuple[int, float, Any]]:
        """{vehicle: (stamp_ns, received_s, pose)} for every vehicle with a sample: at the
        newest stamp every vehicle in ``fresh`` has, where a vehicle has that stamp."""
        newest = {v: self.samples[v][-1] for v in vehicles if self.samples.get(v)}
        common = min((newest[v][0] for v in fresh if v in newest), default=None)
        taken = {}
        for vehicle, last in newest.items():
            at = [s for s in self.samples[vehicle] if s[0] == common]
            taken[vehicle] = at[0] if at else last
        return taken


class TickRows:
    """Rows of values for consecutive ticks, gathered until taken: what an on-board
    lockstep controller sends once per planner tick on ``<ns>/controller_state_batch``
    (one delivery to the monitor instead of one per tick). A row whose tick does not
    follow the last one, or that finds the buffer full, first hands over the rows before
    it, so every batch is a run of consecutive ticks."""

    def __init__(self, columns: int, capacity: int) -> None:
        if columns < 1 or capacity < 1:
            raise ValueError(f'columns and capacity must be >= 1, got {columns!r}, {capacity!r}')
        self.values = np.empty((capacity, columns))
        self.answered_at = np.empty(capacity)
        self.first_tick = 0
        self.count = 0

    def add(self, tick: int, values, answered_at: float) -> tuple[int, np.ndarray, np.ndarray] | None:
        """Append the row of ``tick``; returns the rows taken to make room (see :meth:`take`)."""
        taken = None
        if self.count and (tick != self.first_tick + self.count or self.count == len(self.answered_at)):
            taken = self.take()
        if not self.count:
            self.first_tick = tick
        self.values[self.count] = values
        self.answered_at[self.count] = answered_at
        self.count += 1
        return taken

    def take(self) -> tuple[int, np.ndarray, np.ndarray] | None:
        """(first tick, rows x columns values, answered_at per row) of the rows gathered,
        None if there are none; the buffer is empty afterwards."""
        if not self.count:
            return None
        rows = (self.first_tick, self.values[:self.count].copy(), self.answered_at[:self.count].copy())
        self.count = 0
        return rows
