"""Attractive and repulsive potential fields of Section IV-B, on P = [x, y, z, psi].

Forces are negative gradients of the potentials (Eqs. 51-52); distances include the
heading difference exactly as Eqs. 55 and 66 define them.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from fleet_common.validation import ConfigError, require_non_negative, require_positive


def formation_radius(spacing: float, followers: int) -> float:
    """R = d / (2 sin(pi / n)) (Eq. 47)."""
    if followers < 2:
        raise ConfigError(f'followers: Eq. 47 needs n >= 2 followers, got {followers!r}')
    return spacing / (2.0 * math.sin(math.pi / followers))


def formation_spacing(radius: float, followers: int) -> float:
    """d = 2 R sin(pi / n), Eq. 47 solved for d."""
    if followers < 2:
        raise ConfigError(f'followers: Eq. 47 needs n >= 2 followers, got {followers!r}')
    return 2.0 * radius * math.sin(math.pi / followers)


def attractive_potential(p_i: np.ndarray, p_leader: np.ndarray, radius: float, k_a: float) -> float:
    """U_a = k_a / 2 (r_oi - R)^2 (Eqs. 48, 53)."""
    r = float(np.linalg.norm(np.asarray(p_i) - np.asarray(p_leader)))
    return 0.5 * k_a * (r - radius) ** 2


def attractive_force(p_i: np.ndarray, p_leader: np.ndarray, radius: float, k_a: float) -> np.ndarray:
    """F_o = -k_a (r_oi - R) (P_i - P_o) / r_oi (Eq. 64), zero when P_i = P_o."""
    delta = np.asarray(p_i, dtype=float) - np.asarray(p_leader, dtype=float)
    r = float(np.linalg.norm(delta))  # Eqs. 55, 58-59
    if r == 0.0:
        return np.zeros_like(delta)
    return -k_a * (r - radius) / r * delta


def repulsive_potential(p_i: np.ndarray, p_j: np.ndarray, spacing: float, k_r: float) -> float:
    """U_r = k_r / 2 (r_ij - d)^2 when r_ij < d, else 0 (Eqs. 49, 65)."""
    r = float(np.linalg.norm(np.asarray(p_i) - np.asarray(p_j)))
    return 0.5 * k_r * (r - spacing) ** 2 if r < spacing else 0.0


def repulsive_force(p_i: np.ndarray, p_j: np.ndarray, spacing: float, k_r: float) -> np.ndarray:
    """F_ij = -k_r (r_ij - d) [(P_i - P_j) - (P_j - P_i)] / r_ij for r_ij < d (Eq. 67).

    The bracket equals 2 (P_i - P_j); we keep the paper's factor of 2. Coincident agents
    get no force (the direction is undefined); the inner loops never bring them there.
    ``p_j`` may hold several neighbours, one per row: then one force per row (a planner
    tick evaluates every pair, and a call per pair cost a 12-follower planner 1.4 ms).
    """
    delta = np.asarray(p_i, dtype=float) - np.asarray(p_j, dtype=float)
    r = np.sqrt(np.sum(delta * delta, axis=-1, keepdims=True))  # Eq. 66
    inside = (r < spacing) & (r > 0.0)
    return np.where(inside, -k_r * (r - spacing) / np.where(inside, r, 1.0), 0.0) * (delta - (-delta))


def within_lead(point: np.ndarray, vehicle: np.ndarray, max_lead: float) -> np.ndarray:
    """``point`` moved onto the circle of radius ``max_lead`` around ``vehicle`` if it lies
    outside it (a safety term on top of Eq. 50, not in the paper)."""
    gap = np.asarray(point, dtype=float) - np.asarray(vehicle, dtype=float)
    distance = float(np.linalg.norm(gap))
    return vehicle + gap * (max_lead / distance) if distance > max_lead else np.asarray(point, dtype=float)


def measured_repulsion_offsets(positions: np.ndarray, leader_position: np.ndarray, params: 'FormationParams',
                               valid: np.ndarray) -> np.ndarray:
    """The safety term on top of Eq. 50 (n, 3): Eq. 67 on the followers' measured positions
    (P_i, P_j within D, pairs closer than d - ``SAFETY_BAND``), the measured leader counted
    as one more neighbour at R - ``SAFETY_BAND``, with the gain ``params.measured_repulsion``
    (dimensionless: the result displaces each reference, it is not a velocity). At 0.5 a
    follower a gap g too close to a neighbour has its reference moved g away from it.
    Zero in formation, where no neighbour is nearer than d and the leader not nearer than R."""
    weights = np.array([1.0, 1.0, 0.0 if params.plane == 'horizontal' else 1.0])
    weighted = np.asarray(positions, dtype=float)[:, :3] * weights
    leader = np.asarray(leader_position, dtype=float)[:3] * weights
    gain = params.measured_repulsion
    offsets = np.zeros((weighted.shape[0], 3))
    for i in np.flatnonzero(valid):
        others = weighted[np.flatnonzero(valid)]
        others = others[np.sqrt(np.sum((others - weighted[i]) ** 2, axis=1)) <= params.sensing_range]
        offsets[i] = repulsive_force(weighted[i], others, params.spacing - SAFETY_BAND, gain).sum(axis=0)  # itself: r = 0
        offsets[i] += repulsive_force(weighted[i], leader, params.radius - SAFETY_BAND, gain)
    return offsets


def damping_action(velocity: np.ndarray, damping: float) -> np.ndarray:
    """Da = -c v: the damping term of Eq. 50, on the follower's reference velocity."""
    return -damping * np.asarray(velocity, dtype=float)


REFERENCE_METHODS = ('second_order', 'gradient_flow')
FIELD_POINTS = ('measured', 'reference')
REPULSION_POINTS = ('field_at', 'measured', 'reference')  # 'field_at': where the attraction is
TRACKING_INTEGRAL_WINDOW = 0.05  # m: the tracking integral learns steady offsets, not transients
SAFETY_BAND = 0.05  # m: the measured repulsion leaves errors inside the formation's band to the field


@dataclass(frozen=True)
class FormationParams:
    """Formation geometry, the field's gains and how its force becomes each follower's
    reference; R and d follow Eq. 47 from n when one is missing.

    ``reference`` turns the force F of Eq. 50 into a moving reference point per follower:
    ``'gradient_flow'`` makes F the point's velocity (k_a, k_r in 1/s; the damping term
    is not used), ``'second_order'`` makes F its acceleration (k_a, k_r in 1/s^2, Da =
    -``damping`` v, clipped to ``max_acceleration``); both clip the velocity to
    ``max_speed``. ``field_at`` is where the attraction is evaluated: at the followers'
    ``'measured'`` poses (the inner loops' lag then sits inside the field's loop) or at
    the ``'reference'`` points themselves; ``repulsion_at`` the same for the repulsion
    (``'field_at'``, the default: where the attraction is; ``'measured'`` with the
    attraction on the reference points: a vehicle pushed towards a neighbour pushes that
    neighbour's reference away). ``max_lead`` [m] (0 = off) keeps each point within that
    horizontal distance of its measured vehicle, so a vehicle knocked off its point is
    never asked to chase a point that runs from it. ``measured_repulsion`` (0 = off) adds
    to each published reference the safety term of :func:`measured_repulsion_offsets`,
    the repulsion on the vehicles' measured positions, shortened so that it never takes
    a reference farther than ``measured_repulsion_reach`` [m] from its vehicle (a vehicle
    knocked farther off is left to its own loop); it sees each vehicle where its velocity
    measured over the last period takes it ``measured_repulsion_lookahead`` [s] ahead, so
    a vehicle closing in fast is given way before it is near. ``leader_feedforward`` moves
    every point with the leader's measured displacement since the last planner tick, so a leader step
    translates the formation instead of reshaping it. ``tracking_integral`` [s] (0 = off)
    integrates each follower's reference-minus-measured error while it is inside
    ``TRACKING_INTEGRAL_WINDOW`` and adds it to the reference, removing the inner loop's
    steady offset under a constant disturbance. The defaults are the best of the
    measured comparison (docs/formation-control.md).
    """

    radius: float
    spacing: float
    sensing_range: float = 10.0
    k_a: float = 4.0
    k_r: float = 8.0
    damping: float = 2.8
    max_speed: float = 1.5
    max_acceleration: float = 2.0
    heading_weight: float = 1.0
    plane: str = '3d'
    reference: str = 'gradient_flow'
    field_at: str = 'reference'
    repulsion_at: str = 'field_at'
    max_lead: float = 0.0
    measured_repulsion: float = 0.5
    measured_repulsion_reach: float = 0.7
    measured_repulsion_lookahead: float = 0.3
    leader_feedforward: bool = True
    tracking_integral: float = 1.0

    def __post_init__(self) -> None:
        if self.plane not in ('3d', 'horizontal'):
            raise ConfigError(f"plane: expected '3d' or 'horizontal', got {self.plane!r}")
        if self.reference not in REFERENCE_METHODS:
            raise ConfigError(f'reference: expected one of {list(REFERENCE_METHODS)}, got {self.reference!r}')
        if self.field_at not in FIELD_POINTS:
            raise ConfigError(f'field_at: expected one of {list(FIELD_POINTS)}, got {self.field_at!r}')
        if self.repulsion_at not in REPULSION_POINTS:
            raise ConfigError(f'repulsion_at: expected one of {list(REPULSION_POINTS)}, got {self.repulsion_at!r}')
        require_non_negative('tracking_integral', self.tracking_integral)
        require_non_negative('max_lead', self.max_lead)
        require_non_negative('measured_repulsion', self.measured_repulsion)
        require_non_negative('measured_repulsion_reach', self.measured_repulsion_reach)
        require_non_negative('measured_repulsion_lookahead', self.measured_repulsion_lookahead)
        if not isinstance(self.leader_feedforward, bool):
            raise ConfigError(f'leader_feedforward: expected true or false, got {self.leader_feedforward!r}')
        require_positive('radius', self.radius)
        require_positive('spacing', self.spacing)
        require_positive('sensing_range', self.sensing_range)
        require_positive('k_a', self.k_a)
        require_non_negative('k_r', self.k_r)
        require_non_negative('damping', self.damping)
        require_positive('max_speed', self.max_speed)
        require_positive('max_acceleration', self.max_acceleration)
        require_non_negative('heading_weight', self.heading_weight)

    @classmethod
    def from_counts(cls, followers: int, radius: float | None = None, spacing: float | None = None,
                    **options) -> 'FormationParams':
        """Fill the missing one of R, d by Eq. 47; refuse a pair inconsistent with n."""
        if radius is None and spacing is None:
            raise ConfigError('formation: give radius (R) or spacing (d)')
        if radius is None:
            radius = formation_radius(spacing, followers)
        elif spacing is None:
            spacing = formation_spacing(radius, followers) if followers >= 2 else 2.0 * radius
        elif followers >= 2:
            expected = formation_spacing(radius, followers)
            if abs(expected - spacing) > 1e-3 * expected:
                raise ConfigError(f'formation.spacing: {spacing!r} is inconsistent with radius '
                                  f'{radius!r} and n = {followers} (Eq. 47 gives d = {expected:.4f})')
        return cls(radius=radius, spacing=spacing, **options)


# the formation's numbers that may change in flight: (low, high, as text), read by the
# planner's parameter descriptors and its refusals
LIVE_FORMATION_RANGES: dict[str, tuple[float, float, str]] = {
    'radius': (0.0, math.inf, '> 0'), 'spacing': (0.0, math.inf, '> 0'), 'sensing_range': (0.0, math.inf, '> 0'),
    'k_a': (0.0, math.inf, '> 0'), 'k_r': (0.0, math.inf, '>= 0'), 'damping': (0.0, math.inf, '>= 0'),
    'max_speed': (0.0, math.inf, '> 0'), 'max_acceleration': (0.0, math.inf, '> 0'),
    'heading_weight': (0.0, math.inf, '>= 0'), 'tracking_integral': (0.0, math.inf, '>= 0 (0 = off)'),
    'max_lead': (0.0, math.inf, '>= 0 (0 = off)'), 'measured_repulsion': (0.0, math.inf, '>= 0 (0 = off)'),
    'measured_repulsion_reach': (0.0, math.inf, '>= 0'),
    'measured_repulsion_lookahead': (0.0, math.inf, '>= 0'),
}
FORMATION_DESCRIPTIONS: dict[str, str] = {
    'radius': 'R, distance of each follower to the leader (Eq. 47) [m]; a change sets d by Eq. 47',
    'spacing': 'd, distance between neighbouring followers (Eq. 47) [m]; a change sets R by Eq. 47',
    'sensing_range': 'D, neighbours farther than this are ignored [m]',
    'k_a': 'attractive gain k_a (Eqs. 48, 64) [1/s gradient flow, 1/s^2 second order]',
    'k_r': 'repulsive gain k_r (Eqs. 49, 67) [1/s gradient flow, 1/s^2 second order]',
    'damping': 'c of Da = -c v (Eq. 50), second-order references only [1/s]',
    'max_speed': "speed limit of each follower's reference point [m/s]",
    'max_acceleration': "acceleration limit of the reference point, second order only [m/s^2]",
    'heading_weight': 'weight of the heading difference in the distances of Eqs. 55, 66 [m/rad]',
    'tracking_integral': 'time constant of the tracking integral [s], 0 = off',
    'max_lead': "largest horizontal distance of a follower's reference point from its vehicle [m], 0 = off",
    'measured_repulsion': 'gain of the repulsion on measured positions, added to each reference (Eq. 67), 0 = off',
    'measured_repulsion_reach': "the measured repulsion never takes a reference farther than this from its vehicle [m]",
    'measured_repulsion_lookahead': 'the measured repulsion sees each vehicle where its measured velocity takes it this far ahead [s]',
    'plane': "'3d' (Eqs. 55, 66 on x, y, z, psi) or 'horizontal' (x, y, psi and an altitude spring)",
    'reference': "how the force becomes the reference: 'gradient_flow' or 'second_order'",
    'field_at': "where the attraction (Eq. 64) is evaluated: 'reference' points or 'measured' poses",
    'repulsion_at': "where the repulsion (Eq. 67) is evaluated: 'field_at' (as the attraction), 'measured' or 'reference'",
    'leader_feedforward': "the points move with the leader's measured displacement",
}


def formation_with(params: FormationParams, followers: int, name: str, value: float) -> FormationParams:
    """``params`` with one live number changed (R or d keep Eq. 47 by moving the other);
    ConfigError naming it, the value and what is allowed if it is refused."""
    if name not in LIVE_FORMATION_RANGES:
        raise ConfigError(f'formation.{name}: not a number that can change in flight '
                          f'(those are {", ".join(LIVE_FORMATION_RANGES)})')
    try:
        value = float(value)
        if name == 'radius':
            changes = {'radius': value, 'spacing': formation_spacing(value, followers) if followers >= 2
                       else 2.0 * value}
        elif name == 'spacing':
            changes = {'spacing': value, 'radius': formation_radius(value, followers) if followers >= 2
                       else value / 2.0}
        else:
            changes = {name: value}
        return dataclasses.replace(params, **changes)
    except (ConfigError, ValueError) as error:
        raise ConfigError(f'formation.{name} = {value!r} refused: {error} '
                          f'(allowed: {LIVE_FORMATION_RANGES[name][2]})') from None


def formation_force(index: int, poses: np.ndarray, leader_pose: np.ndarray, velocity: np.ndarray,
                    params: FormationParams, repulsion_poses: np.ndarray | None = None) -> np.ndarray:
    """F = F_o + sum_j F_ij + Da (Eq. 50) for follower ``index``.

    ``poses`` is (n, 4) of all followers' P = [x, y, z, psi], where the attraction F_o
    acts; ``repulsion_poses`` (default ``poses``) the same rows where the repulsion F_ij
    acts (measured poses, while the attraction acts on reference points). Neighbours
    farther than the sensing range D are ignored; the leader is always sensed.

    ``plane = '3d'`` is the paper's field on the 4-D distance of Eq. 55. With
    ``'horizontal'`` the distances leave out z and a spring -k_a (z_i - z_o) holds the
    leader's altitude instead: only then must n followers at R with neighbours >= d form
    the regular polygon (on a sphere, six points spread out in 3-D instead of a ring).
    """
    horizontal = params.plane == 'horizontal'
    weights = np.array([1.0, 1.0, 0.0 if horizontal else 1.0, params.heading_weight])
    weighted = np.asarray(poses, dtype=float) * weights
    force = attractive_force(weighted[index], leader_pose * weights, params.radius, params.k_a)
    repelled = weighted if repulsion_poses is None else np.asarray(repulsion_poses, dtype=float) * weights
    p_i = repelled[index]
    others = np.delete(repelled, index, axis=0)
    sensed = others[np.sqrt(np.sum((others - p_i) ** 2, axis=1)) <= params.sensing_range]
    if len(sensed):
        force = force + repulsive_force(p_i, sensed, params.spacing, params.k_r).sum(axis=0)
    if horizontal:
        force[2] = -params.k_a * (poses[index][2] - leader_pose[2])
    return force + damping_action(velocity, params.damping)


class FormationPlanner:
    """Turns the field into a reference pose per follower, every planner period T.

    Each follower has a reference point (position + yaw) that starts at its first
    measured pose (the first update in which it is valid), at rest, and moves each
    period by the field (as ``params.reference`` says, semi-implicit Euler), the
    leader's displacement (``leader_feedforward``) and the tracking integral; see
    :class:`FormationParams`.
    """

    def __init__(self, params: FormationParams, followers: int, period: float) -> None:
        require_positive('planner_period', period)
        self.params = params
        self.period = period
        self.reference = np.zeros((followers, 4))
        self.velocity = np.zeros((followers, 4))
        self.bias = np.zeros((followers, 4))
        self.offset = np.zeros((followers, 4))  # the measured repulsion, this period
        self.last_leader: np.ndarray | None = None
        self.last_measured: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # for the lookahead
        # per follower: its point has started (two started at a placeholder pose would
        # coincide, and coincident points feel no repulsion)
        self.initialised = np.zeros(followers, dtype=bool)

    def resume(self, references: np.ndarray) -> None:
        """Take up from ``references`` (n, 4), the last ones published (a restarted
        planner), at rest, instead of from the measured poses."""
        self.reference = np.array(references, dtype=float)
        self.velocity[:] = 0.0
        self.bias[:] = 0.0
        self.last_leader = None
        self.last_measured = None
        self.initialised[:] = True

    def _repulsion_poses(self, field_poses: np.ndarray, measured: np.ndarray, points: np.ndarray) -> np.ndarray:
        where = self.params.field_at if self.params.repulsion_at == 'field_at' else self.params.repulsion_at
        if where == self.params.field_at:
            return field_poses
        if where == 'reference':
            return points
        # measured positions with the points' headings: a yaw the vehicles wobble by must
        # not push the points' headings apart through Eq. 66's heading term
        return np.concatenate([measured[:, :3], points[:, 3:]], axis=1)

    def _looked_ahead(self, positions: np.ndarray, leader: np.ndarray,
                      sensed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The positions ``measured_repulsion_lookahead`` ahead at the velocity measured
        over the last period; a vehicle not sensed in both periods is taken at rest."""
        ahead = self.params.measured_repulsion_lookahead / self.period
        seen, seen_leader = positions.copy(), leader.copy()
        if ahead > 0.0 and self.last_measured is not None:
            last_positions, last_leader, last_sensed = self.last_measured
            both = sensed & last_sensed  # positions, the leader's and who was sensed, last period
            seen[both] += ahead * (positions[both] - last_positions[both])
            seen_leader += ahead * (leader - last_leader)
        self.last_measured = positions.copy(), leader.copy(), sensed.copy()
        return seen, seen_leader

    def update(self, follower_poses: np.ndarray, leader_pose: np.ndarray,
               valid: np.ndarray | None = None) -> np.ndarray:
        """References (n, 4) for this period. ``valid[i]`` False holds follower i's
        last reference (its odometry is stale or bad) and drops it as a neighbour."""
        poses = np.asarray(follower_poses, dtype=float)
        count = poses.shape[0]
        valid = np.ones(count, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
        leader_pose = np.asarray(leader_pose, dtype=float)
        if self.last_leader is None:
            self.last_leader = leader_pose.copy()
        leader_step = leader_pose - self.last_leader if self.params.leader_feedforward else np.zeros(4)
        self.last_leader = leader_pose.copy()
        members = np.flatnonzero(valid)
        self.reference[members] += leader_step  # before the field, which then sees the translated points
        starting = valid & ~self.initialised
        self.reference[starting] = poses[starting]
        self.initialised |= valid
        field_poses = (self.reference if self.params.field_at == 'reference' else poses)[members]  # one snapshot
        repulsion_poses = self._repulsion_poses(field_poses, poses[members], self.reference[members])
        second_order = self.params.reference == 'second_order'
        for local, i in enumerate(members):  # local: i's row among the members
            damped = self.velocity[i] if second_order else np.zeros(4)
            force = formation_force(local, field_poses, leader_pose, damped, self.params, repulsion_poses)
            if second_order:
                norm = float(np.linalg.norm(force))
                if norm > self.params.max_acceleration:
                    force = force * (self.params.max_acceleration / norm)
                velocity = self.velocity[i] + force * self.period
            else:
                velocity = force
            speed = float(np.linalg.norm(velocity))
            if speed > self.params.max_speed:
                velocity = velocity * (self.params.max_speed / speed)
            self.velocity[i] = velocity
            self.reference[i] = self.reference[i] + velocity * self.period
            if self.params.max_lead > 0.0:
                self.reference[i, :2] = within_lead(self.reference[i, :2], poses[i, :2], self.params.max_lead)
            if self.params.tracking_integral > 0.0:
                error = self.reference[i] - poses[i]
                error[3] = math.remainder(error[3], math.tau)
                if np.linalg.norm(error) < TRACKING_INTEGRAL_WINDOW:
                    self.bias[i] += error * (self.period / self.params.tracking_integral)
        sensed = valid & self.initialised  # an invalid follower keeps its last offset with its reference
        self.offset[sensed] = 0.0
        if self.params.measured_repulsion > 0.0:
            seen, seen_leader = self._looked_ahead(poses[:, :3], leader_pose[:3], sensed)
            offsets = measured_repulsion_offsets(seen, seen_leader, self.params, sensed)
            # a vehicle already knocked off its reference is not asked to go farther (its
            # inner loop is then near its limit): the offset keeps its error within reach
            error = np.linalg.norm((self.reference + self.bias - poses)[:, :3], axis=1)
            room = np.maximum(self.params.measured_repulsion_reach - error, 0.0)
            length = np.linalg.norm(offsets, axis=1)
            scale = np.where(length > room, room / np.where(length > 0.0, length, 1.0), 1.0)
            self.offset[sensed, :3] = (offsets * scale[:, None])[sensed]
        return self.reference + self.bias + self.offset
