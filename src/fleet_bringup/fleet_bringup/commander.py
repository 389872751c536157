"""``FleetCommander``: a running fleet, commanded from a Python script or a test.

Like nav2_simple_commander's BasicNavigator: an object on the fleet's ROS domain that a
script drives and waits on::

    from fleet_bringup.commander import FleetCommander
    with FleetCommander(domain_id=0) as fleet:
        fleet.takeoff(2.0)
        for x, y in [(2, 0), (2, 2), (0, 2), (0, 0)]:
            fleet.go_to(x, y, 2.0)
            fleet.wait(60.0)
        fleet.land()
        fleet.wait_landed(60.0)

Each call goes through the planner's interfaces (``/fleet/takeoff``, ``/fleet/land``,
``/fleet/go_to``, its ``formation.*`` parameters, the follower set among them); a refusal raises
:class:`CommandRefused` with the planner's message, which names the field and the value.
"""
from __future__ import annotations

import math
import os
import time
from typing import Any

import rclpy
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor

from fleet_msgs.action import GoTo
from fleet_msgs.srv import Land, Takeoff
from formation_planner.command_interfaces import FOLLOWERS_PARAMETER, GO_TO_ACTION, LAND_SERVICE, TAKEOFF_SERVICE


class CommandRefused(RuntimeError):
    """The planner refused a command; the message says why."""


class FleetCommander:
    """Commands the fleet on ``domain_id`` (default: ``ROS_DOMAIN_ID``); ``timeout`` [s]
    bounds each wait for the planner's interfaces and answers."""

    def __init__(self, domain_id: int | None = None, timeout: float = 30.0, name: str | None = None) -> None:
        self.timeout = timeout
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')  # as the fleet's own tools
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name or f'fleet_commander_{os.getpid()}', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.takeoff_client = self.node.create_client(Takeoff, TAKEOFF_SERVICE)
        self.land_client = self.node.create_client(Land, LAND_SERVICE)
        self.go_to_client = ActionClient(self.node, GoTo, GO_TO_ACTION)
        self.leader = str(self._get_planner_parameters(['leader'])[0])
        self.leader_odometry: Odometry | None = None
        self.node.create_subscription(Odometry, f'/{self.leader}/odom_throttle', self._on_odometry, 10)
        self.goal_handle = None
        self.result_future = None
        self.feedback: GoTo.Feedback | None = None

    def __enter__(self) -> 'FleetCommander':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.go_to_client.destroy()
        self.node.destroy_node()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)

    def _on_odometry(self, msg: Odometry) -> None:
        self.leader_odometry = msg

    def _spin_until(self, future, timeout: float | None = None, what: str = 'an answer'):
        self.executor.spin_until_future_complete(future, timeout_sec=timeout or self.timeout)
        if not future.done():
            raise TimeoutError(f'no {what} from the planner within {timeout or self.timeout:g} s')
        return future.result()

    def _call(self, client, request, what: str):
        if not client.wait_for_service(timeout_sec=self.timeout):
            raise TimeoutError(f'{client.srv_name}: not offered within {self.timeout:g} s (is a fleet running?)')
        response = self._spin_until(client.call_async(request), what=what)
        if not response.accepted:
            raise CommandRefused(response.message)
        return response

    def takeoff(self, height: float, duration: float = 0.0, vehicle: str = '') -> None:
        """The fleet (or one follower) rises to ``height`` [m], applied at the next planner tick."""
        self._call(self.takeoff_client, Takeoff.Request(vehicle=vehicle, height=float(height),
                                                        duration=float(duration)), 'take-off answer')

    def land(self, duration: float = 0.0, vehicle: str = '') -> None:
        """The fleet (or one follower) descends to the ground."""
        self._call(self.land_client, Land.Request(vehicle=vehicle, duration=float(duration)), 'land answer')

    def go_to(self, x: float, y: float, z: float, yaw: float = 0.0, duration: float = 0.0,
              speed: float = 0.0) -> None:
        """Send the leader's goal (preempting one in flight); returns once the planner flies
        it (its first feedback), CommandRefused with the reason if it refuses it."""
        if not self.go_to_client.wait_for_server(timeout_sec=self.timeout):
            raise TimeoutError(f'{GO_TO_ACTION}: not offered within {self.timeout:g} s (is a fleet running?)')
        goal = GoTo.Goal(yaw=float(yaw), duration=float(duration), speed=float(speed))
        goal.position.x, goal.position.y, goal.position.z = float(x), float(y), float(z)
        self.feedback = None
        handle = self._spin_until(self.go_to_client.send_goal_async(goal, feedback_callback=self._on_feedback),
                                  what='goal answer')
        if not handle.accepted:
            raise CommandRefused('go_to: the goal was rejected')
        self.goal_handle, self.result_future = handle, handle.get_result_async()
        deadline = time.monotonic() + self.timeout  # a refused goal ends at once, before any feedback
        while self.feedback is None and not self.result_future.done() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        if self.result_future.done() and not self.result_future.result().result.reached:
            raise CommandRefused(self.result_future.result().result.message)

    def _on_feedback(self, message) -> None:
        self.feedback = message.feedback

    def wait(self, timeout: float) -> GoTo.Result:
        """Wait for the goal in flight; its result. CommandRefused if it was refused or
        preempted, TimeoutError after ``timeout`` [s] of wall time."""
        if self.result_future is None:
            raise RuntimeError('wait: no goal was sent')
        answer = self._spin_until(self.result_future, timeout, 'goal result')
        if not answer.result.reached:
            raise CommandRefused(answer.result.message)
        return answer.result

    def cancel(self) -> None:
        """Cancel the goal in flight: the leader holds where its reference is."""
        if self.goal_handle is not None:
            self._spin_until(self.goal_handle.cancel_goal_async(), what='cancel answer')

    def wait_landed(self, timeout: float, height: float = 0.05) -> None:
        """Wait until the leader is within ``height`` [m] of the ground, at rest."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.1)
            odometry = self.leader_odometry
            if odometry is not None and odometry.pose.pose.position.z < height and math.hypot(
                    odometry.twist.twist.linear.x, odometry.twist.twist.linear.y, odometry.twist.twist.linear.z) < 0.05:
                return
        raise TimeoutError(f'the leader did not come to rest on the ground within {timeout:g} s')

    def set_formation(self, radius: float | None = None, spacing: float | None = None, **numbers: float) -> None:
        """Change the formation live (``formation.radius``, ``formation.spacing`` or any
        live number of the field); CommandRefused with the planner's reason."""
        values = {**({'radius': radius} if radius is not None else {}),
                  **({'spacing': spacing} if spacing is not None else {}), **numbers}
        self._set_planner_parameters([
            Parameter(name=f'formation.{name}', value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                                     double_value=float(value)))
            for name, value in values.items()])

    def set_followers(self, names: list[str]) -> None:
        """The follower set (``formation.followers``): a follower left out lands, one added
        takes off into the formation; CommandRefused with the planner's reason."""
        self._set_planner_parameters([Parameter(name=FOLLOWERS_PARAMETER, value=ParameterValue(
            type=ParameterType.PARAMETER_STRING_ARRAY, string_array_value=[str(n) for n in names]))])

    def _set_planner_parameters(self, parameters: list[Parameter]) -> None:
        client = self.node.create_client(SetParameters, '/planner/set_parameters')
        request = SetParameters.Request(parameters=parameters)
        if not client.wait_for_service(timeout_sec=self.timeout):
            raise TimeoutError(f'/planner/set_parameters: not offered within {self.timeout:g} s')
        for result in self._spin_until(client.call_async(request), what='parameter answer').results:
            if not result.successful:
                raise CommandRefused(result.reason)

    def _get_planner_parameters(self, names: list[str]) -> list[Any]:
        client = self.node.create_client(GetParameters, '/planner/get_parameters')
        if not client.wait_for_service(timeout_sec=self.timeout):
            raise TimeoutError(f'/planner: not found within {self.timeout:g} s (is a fleet running on this domain?)')
        values = self._spin_until(client.call_async(GetParameters.Request(names=names)), what='parameters').values
        return [v.string_value if v.type == ParameterType.PARAMETER_STRING else v.double_value for v in values]

    def status(self) -> dict[str, Any]:
        """The leader's last position, and the goal in flight with its last feedback."""
        deadline = time.monotonic() + 2.0  # a new commander has heard no odometry yet
        self.executor.spin_once(timeout_sec=0.0)
        while self.leader_odometry is None and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.1)
        odometry = self.leader_odometry
        position = None if odometry is None else [odometry.pose.pose.position.x, odometry.pose.pose.position.y,
                                                  odometry.pose.pose.position.z]
        goal = None
        if self.result_future is not None:
            goal = {'done': self.result_future.done(),
                    'distance_to_go': None if self.feedback is None else self.feedback.distance_to_go,
                    'formation_error': None if self.feedback is None else self.feedback.formation_error}
        return {'leader': self.leader, 'position': position, 'goal': goal}
