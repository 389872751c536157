"""What the fleet's 3-D display shows, as numbers (pure: no ROS).

The display node (:mod:`fleet_display.display_node`) draws a :class:`SceneFrame` as a
``visualization_msgs/MarkerArray`` of a fixed structure (:func:`marker_slots`): each
vehicle's body and heading at its measured pose, its name, a trail of its last
``trail`` seconds, its reference point; the circle of radius R around the leader; and
the leader's current waypoint. :func:`slot_numbers` gives every number of a frame in
slot order, so the node sends each frame by rewriting the numbers of one serialized
template (``fleet_common.wire``), not by building some twenty messages in Python.

Frames are at display ticks, the first planner tick of each display period (``rate``
Hz of simulated time). In lockstep a frame shows every vehicle's odometry and reference
of exactly that tick, so a run shows, and records, the same frames every time.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from fleet_common.timing import NS_PER_S
from fleet_common.validation import ConfigError, require_finite, require_non_negative
from formation_planner.mission import LeaderMission

CIRCLE_POINTS = 64  # segments of the formation circle
LABEL_HEIGHT = 0.35  # m above the body
PENDING_FRAMES = 20  # display ticks kept waiting for a vehicle's data before they are given up
IDENTITY = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class DisplayParams:
    """``rate``: frames per second of simulated time (0: no display node); ``trail``: the
    seconds of each vehicle's path it draws."""

    rate: float = 20.0
    trail: float = 2.0

    def __post_init__(self) -> None:
        require_non_negative('display.rate', require_finite('display.rate', self.rate))
        require_non_negative('display.trail', require_finite('display.trail', self.trail))

    @property
    def enabled(self) -> bool:
        return self.rate > 0.0

    @property
    def period_ns(self) -> int:
        return round(NS_PER_S / self.rate)

    @property
    def trail_points(self) -> int:
        """Points of each trail (at least 2: a line)."""
        return max(2, math.ceil(self.trail * self.rate) + 1) if self.enabled else 2

    def check_against(self, planner_period: float) -> None:
        """The display reads the planner ticks' odometry, so it cannot show more frames."""
        if self.enabled and self.rate > 1.0 / planner_period * (1 + 1e-9):
            raise ConfigError(f'display.rate: at most 1 / planner_period = {1.0 / planner_period:g} Hz (the display '
                              f'reads the odometry of planner ticks), got {self.rate!r}')


def is_display_tick(stamp_ns: int, period_ns: int, planner_period_ns: int) -> bool:
    """The planner tick at ``stamp_ns`` is the first of its display period."""
    return stamp_ns // period_ns > (stamp_ns - planner_period_ns) // period_ns


def circle_points(center: Sequence[float], radius: float, count: int = CIRCLE_POINTS) -> np.ndarray:
    """(count + 1, 3) points of the horizontal circle of ``radius`` around ``center``, closed."""
    angles = np.linspace(0.0, 2.0 * math.pi, count + 1)
    points = np.empty((count + 1, 3))
    points[:, 0] = center[0] + radius * np.cos(angles)
    points[:, 1] = center[1] + radius * np.sin(angles)
    points[:, 2] = center[2]
    return points


def padded_trail(points: Sequence[Sequence[float]], length: int) -> np.ndarray:
    """(length, 3): the newest ``length`` points, oldest first, the oldest repeated while
    there are fewer (a line strip with repeated points draws the same line)."""
    rows = np.array(points, dtype=float).reshape(-1, 3)[-length:]
    if len(rows) < length:
        rows = np.vstack([np.repeat(rows[:1], length - len(rows), axis=0), rows])
    return rows


@dataclass(frozen=True)
class VehiclePose:
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # x, y, z, w


@dataclass(frozen=True)
class SceneFrame:
    stamp_ns: int
    bodies: Mapping[str, VehiclePose]  # every vehicle's
    trails: Mapping[str, np.ndarray]  # (trail_points, 3), oldest first
    references: Mapping[str, tuple[float, float, float]]
    circle: np.ndarray | None  # around the leader, None without a formation
    waypoint: tuple[float, float, float]


@dataclass(frozen=True)
class MarkerSlot:
    """One marker of the array: namespace, id (the vehicle's index, or 0), shape, its
    vehicle (None for the fleet's own) and how many points it carries."""

    namespace: str
    index: int
    shape: str  # body, arrow, text, line, sphere, cube
    vehicle: str | None
    points: int = 0


def marker_slots(vehicles: Sequence[str], formation: bool, trail_points: int) -> list[MarkerSlot]:
    """The markers of every frame, in order."""
    slots = []
    for index, vehicle in enumerate(vehicles):
        slots += [MarkerSlot('body', index, 'body', vehicle), MarkerSlot('heading', index, 'arrow', vehicle),
                  MarkerSlot('label', index, 'text', vehicle),
                  MarkerSlot('trail', index, 'line', vehicle, trail_points),
                  MarkerSlot('reference', index, 'sphere', vehicle)]
    if formation:
        slots.append(MarkerSlot('formation_circle', 0, 'line', None, CIRCLE_POINTS + 1))
    slots.append(MarkerSlot('waypoint', 0, 'cube', None))
    return slots


def slot_numbers(frame: SceneFrame, slots: Sequence[MarkerSlot]) -> np.ndarray:
    """Per slot, in order: its pose (position, orientation x y z w), then its points."""
    out = []
    for slot in slots:
        body = frame.bodies[slot.vehicle] if slot.vehicle is not None else None
        if slot.namespace in ('body', 'heading'):
            out += [body.position, body.orientation]
        elif slot.namespace == 'label':
            out += [(body.position[0], body.position[1], body.position[2] + LABEL_HEIGHT), IDENTITY]
        elif slot.namespace == 'reference':
            out += [frame.references[slot.vehicle], IDENTITY]
        elif slot.namespace == 'waypoint':
            out += [frame.waypoint, IDENTITY]
        else:  # a line: its points carry it
            out += [(0.0, 0.0, 0.0), IDENTITY,
                    (frame.trails[slot.vehicle] if slot.vehicle is not None else frame.circle).ravel()]
    return np.concatenate([np.asarray(item, dtype=float).ravel() for item in out])


class Scene:
    """Collects each vehicle's odometry and reference and makes the frames of display ticks.

    Lockstep (:meth:`on_odometry` / :meth:`on_reference` return the frames that became
    complete): a frame waits for every vehicle's odometry and reference of its tick.
    Realtime (``lockstep=False``; :meth:`latest_frame`): the newest of each, whenever asked.
    """

    def __init__(self, vehicles: Sequence[str], leader: str, mission: LeaderMission | None, radius: float | None,
                 params: DisplayParams, planner_period_ns: int, lockstep: bool = True) -> None:
        if leader not in vehicles:
            raise ConfigError(f'leader: {leader!r} is not in vehicles {list(vehicles)}')
        self.vehicles, self.leader, self.mission, self.radius = list(vehicles), leader, mission, radius
        self.params, self.planner_period_ns, self.lockstep = params, planner_period_ns, lockstep
        self.slots = marker_slots(self.vehicles, radius is not None, params.trail_points)
        self.trails = {v: deque(maxlen=params.trail_points) for v in self.vehicles}
        self.latest_poses: dict[str, VehiclePose] = {}
        self.latest_references: dict[str, tuple[float, float, float]] = {}
        self.pending: dict[int, tuple[dict, dict]] = {}  # display tick -> (poses, references)
        self.shown_ns = -1

    def set_radius(self, radius: float) -> None:
        if self.radius is not None:  # the slots have a circle only with a formation
            self.radius = radius

    def _due(self, stamp_ns: int) -> bool:
        return self.lockstep and stamp_ns > self.shown_ns and is_display_tick(stamp_ns, self.params.period_ns, self.planner_period_ns)

    def on_odometry(self, vehicle: str, stamp_ns: int, numbers: Sequence[float]) -> list[SceneFrame]:
        """``numbers``: position and orientation, the first 7 of an odometry's numbers."""
        pose = tuple(float(v) for v in numbers[:7])
        if not all(math.isfinite(v) for v in pose):
            return []  # nothing to draw: the vehicle keeps its last pose on screen
        self.latest_poses[vehicle] = VehiclePose(pose[:3], pose[3:7])
        if self._due(stamp_ns):
            self.pending.setdefault(stamp_ns, ({}, {}))[0][vehicle] = self.latest_poses[vehicle]
        return self._complete()

    def on_reference(self, vehicle: str, stamp_ns: int, position: Sequence[float]) -> list[SceneFrame]:
        point = tuple(float(v) for v in position[:3])
        if not all(math.isfinite(v) for v in point):
            return []
        self.latest_references[vehicle] = point
        if self._due(stamp_ns):
            self.pending.setdefault(stamp_ns, ({}, {}))[1][vehicle] = point
        return self._complete()

    def _complete(self) -> list[SceneFrame]:
        frames = []
        for stamp in sorted(self.pending):
            poses, references = self.pending[stamp]
            if len(poses) == len(self.vehicles) and len(references) == len(self.vehicles):
                frames.append(self._frame(stamp, poses, references))
        for stamp in [s for s in self.pending if s <= self.shown_ns]:
            del self.pending[stamp]
        while len(self.pending) > PENDING_FRAMES:  # a vehicle whose data stopped: do not wait for ever
            del self.pending[min(self.pending)]
        return frames

    def latest_frame(self, stamp_ns: int) -> SceneFrame | None:
        """Realtime: the newest pose and reference of each vehicle (its pose where no
        reference came yet); None until every vehicle has sent odometry."""
        if len(self.latest_poses) < len(self.vehicles):
            return None
        references = {v: self.latest_references.get(v, self.latest_poses[v].position) for v in self.vehicles}
        return self._frame(stamp_ns, dict(self.latest_poses), references)

    def _frame(self, stamp_ns: int, poses: Mapping[str, VehiclePose],
               references: Mapping[str, tuple[float, float, float]]) -> SceneFrame:
        self.shown_ns = stamp_ns
        length = self.params.trail_points
        for vehicle in self.vehicles:
            self.trails[vehicle].append(poses[vehicle].position)
        circle = circle_points(poses[self.leader].position, self.radius) if self.radius is not None else None
        waypoint = self.mission.waypoint_at(stamp_ns / NS_PER_S).position if self.mission is not None \
            else references[self.leader]  # no mission: the leader's commanded reference
        return SceneFrame(stamp_ns=stamp_ns, bodies=dict(poses),
                          trails={v: padded_trail(self.trails[v], length) for v in self.vehicles},
                          references=dict(references), circle=circle,
                          waypoint=tuple(float(v) for v in waypoint))
