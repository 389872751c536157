"""Quadrotor model of the paper (Eqs. 6-11), rotor mixer, perturbations, lockstep timing.

Everything here except :mod:`fsmc_dynamics.dynamics_node` is pure Python + numpy and
imports without rclpy.
"""
