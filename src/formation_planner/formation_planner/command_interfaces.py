"""The planner's command interfaces: ``/fleet/takeoff`` and ``/fleet/land`` (services),
``/fleet/go_to`` (an action), ``/goal_pose`` (as RViz's 2D Goal Pose and Foxglove
publish it) and the live parameter ``formation.followers``, the follower set (a follower
left out lands, one added takes off into the formation).

Each request becomes a :class:`~formation_planner.commands.Command`, checked at once
against the fleet as the commands already waiting leave it (a refusal names the field
and the value and changes nothing) and applied at the next planner tick. Every applied
command is logged as one ``fleet-command {json}`` line (tick, time, source, request),
which ``fleet run`` gathers into metrics.json's ``commands`` and ``fleet sim --commands``
replays.
"""
from __future__ import annotations

import json
import math

import numpy as np
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.parameter import Parameter
from rclpy.task import Future

from fleet_common.ros_parameters import declare
from fleet_common.state_odometry import euler_from_quaternion
from fleet_common.validation import ConfigError
from fleet_msgs.action import GoTo
from fleet_msgs.srv import Land, Takeoff

from .commands import ARRIVED, COMMAND_KIND, PHASE_WORDS, Command, log_line

TAKEOFF_SERVICE, LAND_SERVICE, GO_TO_ACTION, GOAL_POSE_TOPIC = '/fleet/takeoff', '/fleet/land', '/fleet/go_to', '/goal_pose'
FOLLOWERS_PARAMETER = 'formation.followers'
WORLD_FRAME = 'world'


class CommandInterfaces:
    """Serves the command interfaces of ``node`` (the planner node) for ``planner`` (its
    :class:`~formation_planner.fleet_planner.FleetPlanner`); ``after_plan`` is called after
    every planner tick."""

    def __init__(self, node, planner, diagnostics) -> None:
        self.node, self.planner, self.diagnostics = node, planner, diagnostics
        self.logged = planner.caught_up  # applied commands already logged (a restart: by its predecessor)
        self.tick_done = Future()
        self.active = None  # the go-to goal being flown
        self.reporting = None  # the goal whose command was applied: its feedback goes out every tick
        self.leader_pose, self.formation_error = np.zeros(4), 0.0  # as of the last planner tick
        node.create_service(Takeoff, TAKEOFF_SERVICE, self.on_takeoff)
        node.create_service(Land, LAND_SERVICE, self.on_land)
        node.create_subscription(PoseStamped, GOAL_POSE_TOPIC, self.on_goal_pose, 10)
        self.action = ActionServer(node, GoTo, GO_TO_ACTION, execute_callback=self.execute_go_to,
                                   goal_callback=lambda goal: GoalResponse.ACCEPT,
                                   handle_accepted_callback=self.on_accepted,
                                   cancel_callback=lambda goal: CancelResponse.ACCEPT)
        self.syncing = False  # the planner itself brings formation.followers up to date
        if planner.followers:
            declare(node, FOLLOWERS_PARAMETER, list(planner.followers), 'the follower set, live: a follower left '
                    'out lands, one added takes off into the formation (d by Eq. 47 for its n)', read_only=False)
            node.add_on_set_parameters_callback(self.on_set_followers)

    def on_set_followers(self, parameters: list[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            if parameter.name == FOLLOWERS_PARAMETER and not self.syncing:
                try:
                    self.planner.set_members(list(parameter.value or []))
                except (ConfigError, TypeError) as error:
                    self.diagnostics.report('refused_parameter', f'refused {FOLLOWERS_PARAMETER}: {error}')
                    return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _sync_followers(self) -> None:
        """formation.followers reads as the follower set the commands have left."""
        members = self.planner.members()
        if self.planner.followers and list(self.node.get_parameter(FOLLOWERS_PARAMETER).value or []) != members:
            self.syncing = True
            try:
                self.node.set_parameters([Parameter(FOLLOWERS_PARAMETER, Parameter.Type.STRING_ARRAY, members)])
            finally:
                self.syncing = False

    def submit(self, command: Command) -> str | None:
        """Queue ``command`` for the next planner tick; the refusal's text, or None."""
        try:
            self.planner.command(command)
        except ConfigError as error:
            self.node.get_logger().warn(f'refused {command.kind} from {command.source}: {error}')
            self.diagnostics.report(f'refused_{command.source}', f'refused {command.kind}: {error}')
            return str(error)
        return None

    def on_takeoff(self, request, response):
        return self._answer(response, lambda: Command('takeoff', vehicle=request.vehicle, height=request.height,
                                                      duration=request.duration, source='service'))

    def on_land(self, request, response):
        return self._answer(response, lambda: Command('land', vehicle=request.vehicle, duration=request.duration,
                                                      source='service'))

    def _answer(self, response, make):
        try:
            refusal = self.submit(make())
        except ConfigError as error:  # a malformed request (NaN, a negative duration)
            refusal = str(error)
        response.accepted = refusal is None
        response.message = refusal or 'accepted: applied at the next planner tick'
        return response

    def on_goal_pose(self, msg: PoseStamped) -> None:
        if msg.header.frame_id != WORLD_FRAME:
            self.diagnostics.report('refused_goal_pose', f'goal_pose.header.frame_id: expected {WORLD_FRAME!r}, '
                                    f'got {msg.header.frame_id!r}; ignored')
            return
        p, q = msg.pose.position, msg.pose.orientation
        try:
            _, _, yaw = euler_from_quaternion((q.x, q.y, q.z, q.w))
            z = p.z if p.z != 0.0 else self.goal_height()  # the 2D tools publish z = 0
            self.submit(Command('go_to', position=(p.x, p.y, z), yaw=float(yaw), source='goal_pose'))
        except (ConfigError, ValueError) as error:
            self.diagnostics.report('refused_goal_pose', f'goal_pose: {error}; ignored')

    def goal_height(self) -> float:
        segment = self.planner.fleet.segment
        return float(segment.goal[2]) if segment is not None else 0.0

    def on_accepted(self, goal_handle) -> None:
        if self.active is not None and self.active.is_active:
            self.active.abort()  # preempted: the new goal replaces it
        self.active = goal_handle
        goal_handle.execute()

    async def execute_go_to(self, goal_handle):
        goal = goal_handle.request
        result = GoTo.Result()
        if goal_handle is not self.active:  # preempted before it started
            result.message = 'preempted by a newer goal'
            return result
        try:
            command = Command('go_to', position=(goal.position.x, goal.position.y, goal.position.z), yaw=goal.yaw,
                              duration=goal.duration, speed=goal.speed, source='action')
            refusal = self.submit(command)
        except ConfigError as error:
            refusal = str(error)
        if refusal is not None:
            goal_handle.abort()
            result.message = refusal
            return result
        self.reporting = goal_handle
        while True:
            await self.tick_done
            if goal_handle is not self.active or not goal_handle.is_active:
                result.message = 'preempted by a newer goal'
                return result
            distance = self.progress()[0]
            result.distance = distance
            if goal_handle.is_cancel_requested:
                here = self.planner.fleet.commanded(self.planner.time, self.planner.last)
                self.submit(Command('go_to', position=tuple(here[:3]), yaw=float(here[3]), source='action'))
                goal_handle.canceled()
                result.message = 'canceled: the leader holds where its reference was'
                return result
            if self.planner.fleet.phase != 'flying':
                goal_handle.abort()
                result.message = f'the fleet is {PHASE_WORDS[self.planner.fleet.phase]}'
                return result
            segment = self.planner.fleet.segment
            if segment is not None and segment.done(self.planner.time) and distance <= ARRIVED:
                goal_handle.succeed()
                result.reached, result.message = True, 'reached'
                return result

    def progress(self) -> tuple[float, float]:
        """The measured leader's distance to its goal and the formation's worst error."""
        distance = self.planner.fleet.goal_distance(self.leader_pose)
        return (math.nan if distance is None else distance), self.formation_error

    def after_plan(self, leader_pose: np.ndarray, poses: dict) -> None:
        """Log the commands applied at this tick and wake the goals waiting on it."""
        self.leader_pose = np.asarray(leader_pose, dtype=float)
        self.formation_error = self.planner.formation_error(poses)
        applied = self.planner.fleet.applied
        for entry in applied[self.logged:]:
            self.node.get_logger().info(log_line(entry))
            # in the bag too, so `fleet report` finds the command
            self.diagnostics.announce(COMMAND_KIND, f"{entry['request']['kind']} from {entry['source']} at "
                                      f"t = {entry['time']} s", values={'entry': json.dumps(entry)})
        self.logged = len(applied)
        if self.planner.plan_ended is not None:
            t, source, dropped = self.planner.plan_ended
            self.node.get_logger().info(f"the scenario's mission ends at t = {t:.3f} s: a command from {source} "
                                        f'took the fleet over ({dropped} scheduled commands dropped)')
            self.planner.plan_ended = None
        self._sync_followers()
        for command, reason in self.planner.refused:
            self.diagnostics.report(f'refused_{command.source}', f'refused {command.kind} at its tick: {reason}')
        self.planner.refused.clear()
        # feedback from here, not from the goal's task: that one runs when the executor
        # gets to it, which on a loaded host can be a few times per goal
        goal = self.reporting
        if goal is not None and goal is self.active and goal.is_active:
            distance, error = self.progress()
            goal.publish_feedback(GoTo.Feedback(distance_to_go=distance, formation_error=error))
        done, self.tick_done = self.tick_done, Future()
        done.set_result(True)

