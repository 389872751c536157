"""What the live fault tests send a node and how they read its answers: hovering states,
odometry, the safe command, stamps and diagnostics."""
import numpy as np
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry

from fleet_common.messages import odometry_message, stamp_ns_of
from fleet_common.state_odometry import odometry_from_state, state_from_odometry
from fsmc_controller.config import ControllerConfig
from fsmc_controller.fsmc import FsmcController
from fsmc_dynamics.model import QuadrotorParams, initial_state

HOVER = QuadrotorParams().hover_thrust
SAFE = (HOVER, 0.0, 0.0, 0.0)  # the documented safe command
MS = 1_000_000  # one tick of 1 ms, in ns
REFERENCE = [0.0, 0.0, 1.0, 0.0]


def odometry(vehicle: str, stamp: int, position=(0.0, 0.0, 1.0)) -> Odometry:
    return odometry_message(odometry_from_state(initial_state(position)), stamp, f'{vehicle}/base_link')


def flying_state(tick: int) -> np.ndarray:
    """Rolled by 0.2 rad and sinking: the controller's normal answer is far from the
    safe command (full thrust, a roll torque), so a test can tell the two apart."""
    state = initial_state((0.01 * tick, 0.0, 1.0))
    state[3], state[8] = 0.2, -0.5
    return state


def flying_odometry(stamp: int, tick: int, vehicle: str = 'uav5') -> Odometry:
    return odometry_message(odometry_from_state(flying_state(tick)), stamp, f'{vehicle}/base_link')


def reported(diagnostics: list, fragment: str) -> bool:
    return any(fragment in status.name for array in diagnostics for status in array.status)


def reported_exactly(diagnostics: list, name: str) -> bool:
    return any(status.name == name for array in diagnostics for status in array.status)


def stamps(messages: list) -> list[int]:
    return [stamp_ns_of(m.header.stamp) for m in messages]


def wrench(msg: WrenchStamped) -> tuple[float, ...]:
    w = msg.wrench
    return (w.force.z, w.torque.x, w.torque.y, w.torque.z)


def answer_at(commands: list, stamp: int) -> tuple[float, ...]:
    return wrench(next(c for c in commands if stamp_ns_of(c.header.stamp) == stamp))


def safe_mode_at(states: list, stamp: int) -> float:
    msg = next(s for s in states if stamp_ns_of(s.header.stamp) == stamp)
    return msg.safe_mode


def offline_answers(steps: list[tuple[np.ndarray, list[float]]], sample_time: float = 0.001) -> list[np.ndarray]:
    """The commands an FsmcController with the node's defaults gives for (state, reference)
    steps, each state measured through its odometry as the node measures it."""
    controller = FsmcController(QuadrotorParams(), ControllerConfig(sample_time=sample_time))
    return [controller.step_row(state_from_odometry(odometry_from_state(state)), np.array(reference))[0].copy()
            for state, reference in steps]
