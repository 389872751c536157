"""Quadrotor model of the paper (Eqs. 6-11), rotor mixer, perturbations, dynamics node.

Everything here except :mod:`fsmc_dynamics.dynamics_node` and
:mod:`fsmc_dynamics.model_parameters` is pure Python + numpy and imports without rclpy.
"""
