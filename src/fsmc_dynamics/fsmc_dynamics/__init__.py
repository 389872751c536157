"""Quadrotor model of the paper (Eqs. 6-11), rotor mixer, perturbations, lockstep timing.

Everything here except :mod:`fsmc_dynamics.dynamics_node` is pure Python + numpy and
imports without rclpy.
"""
import os

# numpy's OpenBLAS keeps worker threads that busy-wait after each call; with one
# process per node (or per GA worker) on two cores they take the CPU the work needs.
# Set before numpy loads; the other packages import this one first.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
