"""Bookkeeping of a realtime vehicle's inputs, pure so it is tested without ROS: whether a
stamp is trusted, references checked for a second source and scheduled for the step they
take effect at, the spacing of odometry stamps, and the planner's common instant."""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

from .validation import ConfigError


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
