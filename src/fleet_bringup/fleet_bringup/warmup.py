"""Compile every kernel once (``make setup`` runs this): numba caches the machine code
(in ``fleet_common.jit.kernel_cache_dir``), so the first node processes of a fresh clone
load it in about 0.3 s instead of each compiling it at once (about 10-20 s apiece on two
shared cores). The caches of earlier sources are removed."""
from __future__ import annotations

from fleet_common.process_setup import prepare_process

prepare_process()  # first: one OpenBLAS thread and the CPU affinity, before any thread starts

import shutil
import time

import numpy as np


def remove_stale_caches() -> None:
    from fleet_common.jit import kernel_cache_dir
    current = kernel_cache_dir()
    for stale in current.parent.iterdir() if current is not None and current.parent.is_dir() else ():
        if stale != current and stale.is_dir():
            shutil.rmtree(stale)


def main() -> None:
    started = time.perf_counter()
    remove_stale_caches()
    from fleet_bringup.scenario import load_scenario
    from fleet_bringup.sim.offline import simulate
    from fleet_bringup.tune.tuning import candidate_costs
    from fleet_common.state_odometry import (
        odometry_array,
        odometry_from_state,
        state_from_odometry,
        state_from_odometry_numbers,
    )
    from fsmc_controller.fsmc import ControllerConfig, FsmcController
    from fsmc_dynamics.model import Quadrotor, QuadrotorParams, initial_state, state_derivative

    params = QuadrotorParams()
    hover = initial_state((0.0, 0.0, 1.0))
    for method in ('oustaloup', 'grunwald_letnikov'):
        FsmcController(params, ControllerConfig(fractional_method=method)).step(hover, np.array([0.0, 0.0, 1.0, 0.0]))
    Quadrotor(params, hover).advance(0.0, 0.001, np.zeros(4))
    state_derivative(params, hover, np.zeros(4), np.zeros(6))
    state_from_odometry(odometry_from_state(hover))
    state_from_odometry_numbers(odometry_array(hover))  # the compiled check
    for name in ('paper_single', 'paper_formation'):
        simulate(load_scenario(name, duration=0.1))
    candidate_costs(load_scenario('paper_single', duration=0.01), ['alpha'], np.array([[0.5]]))
    print(f'kernels compiled and cached in {time.perf_counter() - started:.1f} s')


if __name__ == '__main__':
    main()
