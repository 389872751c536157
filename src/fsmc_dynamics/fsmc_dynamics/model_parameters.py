"""The quadrotor model as ROS parameters (``model.mass``, ``model.inertia``, ...), for
the nodes that need it (dynamics, controller); defaults are :class:`QuadrotorParams`'s."""
from __future__ import annotations

from dataclasses import fields

from rclpy.node import Node

from .model import QuadrotorParams


def declare_model(node: Node) -> QuadrotorParams:
    """Declare a ``model.*`` parameter per :class:`QuadrotorParams` field and build the
    validated model from their values."""
    defaults = QuadrotorParams()
    values = {}
    for item in fields(QuadrotorParams):
        default = getattr(defaults, item.name)
        value = node.declare_parameter(f'model.{item.name}',
                                       list(default) if isinstance(default, tuple) else default).value
        values[item.name] = tuple(float(v) for v in value) if isinstance(value, list) else value
    return QuadrotorParams(**values)
