"""The quadrotor model as ROS parameters (``model.mass``, ``model.inertia``, ...), for
the nodes that need it (dynamics, controller); defaults are :class:`QuadrotorParams`'s."""
from __future__ import annotations

from dataclasses import fields

from rclpy.node import Node

from fleet_common.ros_parameters import declare

from .model import QuadrotorParams

MODEL_DESCRIPTIONS = {
    'mass': 'vehicle mass m [kg]', 'inertia': 'inertia (Ixx, Iyy, Izz) [kg m^2]', 'gravity': 'g [m/s^2]',
    'arm_length': 'rotor arm length [m]', 'thrust_coefficient': 'k_F, rotor thrust per squared speed [N s^2]',
    'drag_coefficient': 'k_M, rotor drag torque per squared speed [N m s^2]',
    'thrust_limits': 'u1 limits [N]', 'roll_torque_limits': 'u2 limits [N m]',
    'pitch_torque_limits': 'u3 limits [N m]', 'yaw_torque_limits': 'u4 limits [N m]',
    'input_saturation': "'wrench' (each input to its limits) or 'rotors' (and the rotor envelope)",
    'max_rotor_speed': 'rotor speed limit for the rotor envelope [rad/s], 0 = from the thrust limit',
}


def declare_model(node: Node) -> QuadrotorParams:
    """Declare a ``model.*`` parameter per :class:`QuadrotorParams` field and build the
    validated model from their values."""
    defaults = QuadrotorParams()
    values = {}
    for item in fields(QuadrotorParams):
        default = getattr(defaults, item.name)
        value = declare(node, f'model.{item.name}', list(default) if isinstance(default, tuple) else default,
                        MODEL_DESCRIPTIONS[item.name])
        values[item.name] = tuple(float(v) for v in value) if isinstance(value, list) else value
    return QuadrotorParams(**values)
