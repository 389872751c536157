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
    resumed_at: int = -1  # a restarted planner's first tick
    poses: dict[str, Any] = field(default_factory=dict)
    done: dict[int, Any] = field(default_factory=dict)  # last published outputs

    def on_odometry(self, vehicle: str, stamp_ns: int, pose: Any) -> str:
        """'ready' (all poses for this planner tick), 'collecting', 'repeat', 'ignore'
        (between planner ticks, or long past) or 'unexpected' (off the tick grid, an unknown
        vehicle, or a planner tick this barrier has not reached).

        At the tick a restarted planner resumed at (``resumed_at``), a vehicle one planner
        tick ahead holds this tick's reference already: the dead planner sent it. That
        pose stands in for the one it will not send again (the next one it sends again
        while it waits). Anywhere else no vehicle can be ahead of the barrier."""
        tick = self.clock.tick_of(stamp_ns)
        if tick is None or vehicle not in self.vehicles:
            return 'unexpected'
        if not self.clock.is_planner_tick(tick):
            return 'ignore'
        if tick < self.tick:
            return 'repeat' if tick in self.done else 'ignore'
        if tick > self.tick and (self.tick != self.resumed_at or vehicle in self.poses
                                 or tick != self.tick + self.clock.planner_period_ticks):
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
