"""The controller's configuration as ROS parameters (``reference_bandwidth``,
``fsmc.lambda_z``, ...), for the controller node; defaults are :class:`ControllerConfig`'s."""
from __future__ import annotations

from rclpy.node import Node

from fleet_common.ros_parameters import declare

from .config import ControllerConfig

CONFIG_DESCRIPTIONS = {
    'reference_bandwidth': 'bandwidth of the x, y, z, psi reference filters [rad/s]',
    'reference_damping': 'damping ratio of the reference filters [1]',
    'attitude_filter_bandwidth': 'bandwidth of the theta_d, phi_d filter and differentiator [rad/s]',
    'attitude_filter_damping': 'damping ratio of the attitude filter [1]',
    'max_tilt': 'limit of theta_d and phi_d [rad]',
    'fractional_method': "D^alpha by 'oustaloup' or 'grunwald_letnikov'",
    'oustaloup_order': 'Oustaloup order N (2N + 1 pole/zero pairs) [1]',
    'oustaloup_band': 'Oustaloup band [w_b, w_h] [rad/s]',
    'gl_memory': 'Grunwald-Letnikov memory [samples], 0 = full',
}


def declare_controller_config(node: Node, sample_time: float) -> ControllerConfig:
    """Declare every ControllerConfig field as a parameter (nested as ``fsmc.lambda_z``):
    the gains live (``config.LIVE_PARAMETERS``, taken by :class:`LiveParameters`), the rest
    read-only."""
    defaults = ControllerConfig(sample_time=sample_time).to_dict()
    spec: dict = {}
    for key, value in defaults.items():
        if key == 'sample_time' or isinstance(value, dict):
            continue
        if value is None:  # gl_memory: 0 means full memory
            spec[key] = declare(node, key, 0, CONFIG_DESCRIPTIONS[key]) or None
        else:
            spec[key] = declare(node, key, value, CONFIG_DESCRIPTIONS[key])
    spec['sample_time'] = sample_time
    return ControllerConfig.from_dict(spec)
