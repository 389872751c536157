"""Deterministic simulated time shared by the nodes and the offline simulator.

Time is counted in integer nanoseconds so every process derives bit-identical stamps
from a tick index: t_k = k * sample_time_ns. The planner (and the leader mission) run
on every ``planner_period_ticks``-th tick; those ticks are the fleet-wide barrier of
the lockstep protocol (see README, "Time").
"""
from __future__ import annotations

from dataclasses import dataclass

from .validation import ConfigError

NS_PER_S = 1_000_000_000

# defaults the nodes (run alone) and the scenario file share, declared once here
DEFAULT_SAMPLE_TIME = 0.001  # s
DEFAULT_PLANNER_PERIOD = 0.02  # s
DEFAULT_MAX_STAMP_AGE = 0.5  # s: realtime, a stamp further than this from the receiver's clock is not trusted
DEFAULT_STEP_TIMEOUT = 5.0  # s: lockstep, a tick not completed within this stops the run
DEFAULT_STALE_ODOMETRY = 1.0  # s: realtime, the planner drops a vehicle whose odometry is older
DEFAULT_COMMAND_TIMEOUT = 0.05  # s: realtime, a dynamics node without a fresh command applies the safe input


@dataclass(frozen=True)
class SimClock:
    sample_time_ns: int
    planner_period_ticks: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.sample_time_ns, int) or self.sample_time_ns <= 0:
            raise ConfigError(f'sample_time_ns: must be a positive integer, got {self.sample_time_ns!r}')
        if not isinstance(self.planner_period_ticks, int) or self.planner_period_ticks < 1:
            raise ConfigError(f'planner_period_ticks: must be an integer >= 1, '
                              f'got {self.planner_period_ticks!r}')

    @classmethod
    def from_seconds(cls, sample_time: float, planner_period: float | None = None) -> 'SimClock':
        sample_time_ns = round(sample_time * NS_PER_S)
        if sample_time_ns <= 0 or abs(sample_time_ns - sample_time * NS_PER_S) > 1e-3:
            raise ConfigError(f'sample_time: must be a positive whole number of ns, got {sample_time!r}')
        ticks = 1
        if planner_period is not None:
            ratio = planner_period / sample_time
            ticks = round(ratio)
            if ticks < 1 or abs(ratio - ticks) > 1e-9:
                raise ConfigError(f'planner_period: must be a whole multiple of sample_time '
                                  f'{sample_time!r}, got {planner_period!r}')
        return cls(sample_time_ns, ticks)

    @property
    def sample_time(self) -> float:
        return self.sample_time_ns / NS_PER_S

    def stamp_ns(self, tick: int) -> int:
        return tick * self.sample_time_ns

    def time(self, tick: int) -> float:
        return tick * self.sample_time_ns / NS_PER_S

    def tick_of(self, stamp_ns: int) -> int | None:
        """The tick of an exact stamp, or None when the stamp is off the tick grid."""
        tick, rest = divmod(stamp_ns, self.sample_time_ns)
        return tick if rest == 0 else None

    def is_planner_tick(self, tick: int) -> bool:
        return tick % self.planner_period_ticks == 0

    def planner_tick_at_or_before(self, tick: int) -> int:
        return tick - tick % self.planner_period_ticks

    def ticks_for(self, duration: float) -> int:
        return int(round(duration * NS_PER_S)) // self.sample_time_ns


def split_stamp(stamp_ns: int) -> tuple[int, int]:
    """(sec, nanosec) of a builtin_interfaces/Time."""
    return divmod(stamp_ns, NS_PER_S)


ONBOARD_BURST = 25  # steps a realtime on-board loop takes in one timer run at most (50 ms at 2 ms)


@dataclass
class WallClockSteps:
    """Realtime, on board: a vehicle's fixed steps k = 0, 1, ... fall due at
    ``origin_ns + k * sample_time_ns`` of the wall clock, the origin on the wall grid of
    ``sample_time_ns`` (every vehicle on the same grid, so the monitor bins each sample on
    a tick of its own). A late timer run takes every step that fell due since the last,
    at most ``burst`` per run, so its controller and physics stay in fixed steps however
    the host schedules the process; the lag is repaid over the next runs."""

    sample_time_ns: int
    burst: int = ONBOARD_BURST
    origin_ns: int | None = None
    taken: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.sample_time_ns, int) or self.sample_time_ns <= 0:
            raise ConfigError(f'sample_time_ns: must be a positive integer, got {self.sample_time_ns!r}')
        if not isinstance(self.burst, int) or self.burst < 1:
            raise ConfigError(f'burst: must be an integer >= 1, got {self.burst!r}')

    def due(self, now_ns: int) -> int:
        """How many steps to take now (the first call starts the grid at the step that
        begins at or before ``now_ns``)."""
        if self.origin_ns is None:
            self.origin_ns = now_ns - now_ns % self.sample_time_ns
        behind = (now_ns - self.origin_ns) // self.sample_time_ns + 1 - self.taken
        return max(0, min(behind, self.burst))

    def stamp_ns(self) -> int:
        """The wall-clock stamp of the next step to take."""
        if self.origin_ns is None:
            raise RuntimeError('WallClockSteps.stamp_ns before the first due()')
        return self.origin_ns + self.taken * self.sample_time_ns

    def took(self) -> None:
        self.taken += 1
