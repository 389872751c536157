"""One controller sample of one member of a batch (vehicles of a fleet, or GA
candidates) as a compiled kernel: the law (:mod:`fsmc_controller.law`), the fractional
operator and the filters, with the safe command when an input or the law is not finite.
:class:`fsmc_controller.fsmc.FsmcController` holds the arrays it works on."""
from __future__ import annotations

import math

import numpy as np

from fleet_common.jit import kernel

from .filters import second_order_update
from .fractional import (
    OUSTALOUP,
    gl_commit,
    gl_output,
    oustaloup_commit,
    oustaloup_output,
)
from .law import SAFE_MODE_COLUMN, SATURATED_START, WORK_SIZE, law_inputs, law_outputs

CONTROLLER_SCRATCH = 8 + WORK_SIZE + 8 + 4 + 2 + 4  # working memory of one member step


@kernel
def controller_member_step(b, states, references, initialised, ref_value, ref_rate, ref_ad, ref_bd, ref_bandwidth,
                           ref_damping, att_value, att_rate, att_ad, att_bd, att_bandwidth, att_damping, lam, rho,
                           k, kp, kd, eps, max_tilt, constants, u_low, u_high, safe, method, frac_a, frac_b,
                           frac_c, frac_d, frac_e, frac_f, commands, diag, scratch):
    """One sample of member ``b`` (see :class:`FsmcController`); the filters and the
    fractional memory move on only when the inputs and the raw command are finite.

    ``frac_a``-``frac_f`` hold the fractional operator's memory per (member, channel):
    Oustaloup (state, decay, input gain, residues, feedthrough, -) or Grunwald-Letnikov
    (history, weights, -, -, h^-alpha, sample count). ``scratch`` is working memory of
    ``CONTROLLER_SCRATCH`` values."""
    state, reference, out = states[b], references[b], diag[b]
    finite = True
    for i in range(state.shape[0]):
        finite = finite and math.isfinite(state[i])
    for i in range(4):
        finite = finite and math.isfinite(reference[i])
    if finite and not initialised[b]:
        # start the filtered reference where the vehicle is, at rest: a first reference
        # far away is then approached smoothly, not as a step
        ref_value[b, 0], ref_value[b, 1], ref_value[b, 2], ref_value[b, 3] = state[0], state[1], state[2], state[5]
        ref_rate[b, :] = 0.0
        att_value[b, :] = 0.0
        att_rate[b, :] = 0.0
        initialised[b] = True
    channels, work = scratch[0:8], scratch[8:8 + WORK_SIZE]
    frac, u_raw = scratch[8 + WORK_SIZE:16 + WORK_SIZE], scratch[16 + WORK_SIZE:20 + WORK_SIZE]
    attitude_raw, surfaces = scratch[20 + WORK_SIZE:22 + WORK_SIZE], scratch[22 + WORK_SIZE:26 + WORK_SIZE]
    ok = finite
    if finite:
        law_inputs(state, reference, ref_value[b], ref_rate[b], ref_bandwidth[b], ref_damping[b], att_value[b],
                   att_rate[b], channels, work)
        for c in range(8):
            if method == OUSTALOUP:
                frac[c] = oustaloup_output(frac_a[b, c], frac_d[b, c], frac_e[b, c], channels[c])
            else:
                frac[c] = gl_output(frac_a[b, c], frac_b[b, c], frac_f[b, c], frac_e[b, c], channels[c])
        law_outputs(state, frac, channels, work, ref_value[b], att_value[b], att_rate[b], att_bandwidth[b],
                    att_damping[b], lam[b], rho[b], k[b], kp[b], kd[b], eps, max_tilt, constants, u_raw,
                    attitude_raw, out, surfaces)
        for i in range(4):
            ok = ok and math.isfinite(u_raw[i])
    else:
        out[:] = math.nan
    if ok:
        for c in range(8):
            if method == OUSTALOUP:
                oustaloup_commit(frac_a[b, c], frac_b[b, c], frac_c[b, c], channels[c])
            else:
                frac_f[b, c] = gl_commit(frac_a[b, c], frac_f[b, c], channels[c])
        for i in range(4):
            ref_value[b, i], ref_rate[b, i] = second_order_update(ref_ad[b, i], ref_bd[b, i], ref_value[b, i],
                                                                  ref_rate[b, i], reference[i])
        for i in range(2):
            att_value[b, i], att_rate[b, i] = second_order_update(att_ad[b, i], att_bd[b, i], att_value[b, i],
                                                                  att_rate[b, i], attitude_raw[i])
    else:
        u_raw[:] = safe
    for i in range(4):
        commands[b, i] = min(max(u_raw[i], u_low[i]), u_high[i])
        out[SATURATED_START + i] = 1.0 if commands[b, i] != u_raw[i] else 0.0
    out[SAFE_MODE_COLUMN] = 0.0 if ok else 1.0


@kernel
def controller_step_kernel(states, references, initialised, ref_value, ref_rate, ref_ad, ref_bd, ref_bandwidth,
                           ref_damping, att_value, att_rate, att_ad, att_bd, att_bandwidth, att_damping, lam, rho,
                           k, kp, kd, eps, max_tilt, constants, u_low, u_high, safe, method, frac_a, frac_b,
                           frac_c, frac_d, frac_e, frac_f, commands, diag):
    scratch = np.empty(CONTROLLER_SCRATCH)
    for b in range(states.shape[0]):
        controller_member_step(b, states, references, initialised, ref_value, ref_rate, ref_ad, ref_bd,
                               ref_bandwidth, ref_damping, att_value, att_rate, att_ad, att_bd, att_bandwidth,
                               att_damping, lam, rho, k, kp, kd, eps, max_tilt, constants, u_low, u_high, safe,
                               method, frac_a, frac_b, frac_c, frac_d, frac_e, frac_f, commands, diag, scratch)
