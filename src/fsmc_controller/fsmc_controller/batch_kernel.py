"""One controller sample of one member of a batch (vehicles of a fleet, or GA
candidates) as a compiled kernel: the law (:mod:`fsmc_controller.law`), the fractional
operator and the filters, with the safe command when an input or the law is not finite.

The kernels take their arrays in named groups (namedtuples of numpy arrays, which numba
compiles to plain field accesses): ``ControllerArrays`` is everything a batch's
controller holds, ``StepScratch`` the working memory of one member's sample.
:class:`fsmc_controller.fsmc.FsmcController` builds the first, the callers the second.
"""
from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from fleet_common.jit import kernel

from .filters import second_order_update
from .fractional import OUSTALOUP, gl_commit, gl_output, oustaloup_commit, oustaloup_output
from .law import SAFE_MODE_COLUMN, SATURATED_START, law_inputs, law_outputs

FilterArrays = namedtuple('FilterArrays', 'value rate ad bd bandwidth damping')
FilterArrays.__doc__ = """A bank of second-order filters per member: value x and rate x' (B, C),
the exact ZOH matrices ad (B, C, 2, 2) and bd (B, C, 2), bandwidth and damping (B, C).
C = 4 for the references (x, y, z, psi), 2 for the attitude differentiator (phi_d, theta_d)."""

GainArrays = namedtuple('GainArrays', 'lam rho k kp kd eps max_tilt')
GainArrays.__doc__ = """The law's gains per member: lambda, rho, k (B, 4: z, phi, theta, psi),
the PD gains kp, kd (B, 2: x, y), the boundary layer eps (B,) and the tilt limit max_tilt (rad)."""

LimitArrays = namedtuple('LimitArrays', 'constants u_low u_high safe')
LimitArrays.__doc__ = """Of the vehicle model: [m, Ixx, Iyy, Izz, g] (``model_constants``), the
input saturation u_low, u_high (4,) and the safe command (4,): hover thrust, no torque."""

FractionalArrays = namedtuple('FractionalArrays',
                              'method state decay gain_in residues feedthrough history weights scale count')
FractionalArrays.__doc__ = """The memory of D^alpha per member and channel (8: e, e' of z, phi,
theta, psi). ``method`` is OUSTALOUP or GRUNWALD_LETNIKOV; the other method's arrays are
unused placeholders. Oustaloup (modal form, exact ZOH): state, decay, gain_in, residues
(B, 8, 2N+1) and feedthrough (B, 8). Grunwald-Letnikov: history and weights (B, 8, memory),
scale h^-alpha (B, 8) and count, the samples held (B, 8, int64)."""

ControllerArrays = namedtuple('ControllerArrays', 'initialised reference attitude gains limits fractional')
ControllerArrays.__doc__ = """Everything the compiled controller of a batch of B members works on:
``initialised`` (B,) bool, the reference and attitude ``FilterArrays``, ``GainArrays``,
``LimitArrays`` and ``FractionalArrays``."""

StepScratch = namedtuple('StepScratch', 'channels e_pos e_vel ref_acc frac u_raw attitude_raw surfaces')
StepScratch.__doc__ = """Working memory of one member's sample: the D^alpha inputs ``channels``
(8) and their D^alpha ``frac`` (8), the position and velocity errors (3 each), the
reference accelerations (4: x, y, z, psi), the raw command (4), the raw attitude
reference (2: phi_d, theta_d) and the sliding surfaces (4: z, phi, theta, psi)."""


@kernel
def make_step_scratch():
    """A ``StepScratch``: views of one buffer, allocated once per kernel call."""
    buffer = np.empty(8 + 3 + 3 + 4 + 8 + 4 + 2 + 4)
    return StepScratch(buffer[0:8], buffer[8:11], buffer[11:14], buffer[14:18], buffer[18:26], buffer[26:30],
                       buffer[30:32], buffer[32:36])


@kernel
def controller_member_step(b, states, references, arrays, commands, diag, scratch):
    """One sample of member ``b`` of ``arrays`` (a ``ControllerArrays``): reads
    ``states[b]`` and ``references[b]``, writes ``commands[b]`` and ``diag[b]``. The
    filters and the fractional memory move on only when the inputs and the raw command
    are finite; otherwise the member gets the safe command and ``safe_mode``."""
    state, reference, out = states[b], references[b], diag[b]
    ref, att, fractional, limits = arrays.reference, arrays.attitude, arrays.fractional, arrays.limits
    finite = True
    for i in range(state.shape[0]):
        finite = finite and math.isfinite(state[i])
    for i in range(4):
        finite = finite and math.isfinite(reference[i])
    if finite and not arrays.initialised[b]:
        # start the filtered reference and the attitude differentiator where the vehicle
        # is, moving as it moves (bumpless): a first reference far away is approached
        # smoothly, and a controller (re)started in flight kicks no torque
        ref.value[b, 0], ref.value[b, 1], ref.value[b, 2], ref.value[b, 3] = state[0], state[1], state[2], state[5]
        ref.rate[b, 0], ref.rate[b, 1], ref.rate[b, 2], ref.rate[b, 3] = state[6], state[7], state[8], state[11]
        att.value[b, 0], att.value[b, 1] = state[3], state[4]
        att.rate[b, 0], att.rate[b, 1] = state[9], state[10]
        arrays.initialised[b] = True
    channels, u_raw = scratch.channels, scratch.u_raw
    ok = finite
    if finite:
        law_inputs(b, state, reference, arrays, scratch)
        for c in range(8):
            if fractional.method == OUSTALOUP:
                scratch.frac[c] = oustaloup_output(fractional.state[b, c], fractional.residues[b, c],
                                                   fractional.feedthrough[b, c], channels[c])
            else:
                scratch.frac[c] = gl_output(fractional.history[b, c], fractional.weights[b, c],
                                            fractional.count[b, c], fractional.scale[b, c], channels[c])
        law_outputs(b, state, arrays, scratch, out)
        for i in range(4):
            ok = ok and math.isfinite(u_raw[i])
    else:
        out[:] = math.nan
    if ok:
        for c in range(8):
            if fractional.method == OUSTALOUP:
                oustaloup_commit(fractional.state[b, c], fractional.decay[b, c], fractional.gain_in[b, c],
                                 channels[c])
            else:
                fractional.count[b, c] = gl_commit(fractional.history[b, c], fractional.count[b, c], channels[c])
        for i in range(4):
            ref.value[b, i], ref.rate[b, i] = second_order_update(ref.ad[b, i], ref.bd[b, i], ref.value[b, i],
                                                                  ref.rate[b, i], reference[i])
        for i in range(2):
            att.value[b, i], att.rate[b, i] = second_order_update(att.ad[b, i], att.bd[b, i], att.value[b, i],
                                                                  att.rate[b, i], scratch.attitude_raw[i])
    else:
        u_raw[:] = limits.safe
    for i in range(4):
        commands[b, i] = min(max(u_raw[i], limits.u_low[i]), limits.u_high[i])
        out[SATURATED_START + i] = 1.0 if commands[b, i] != u_raw[i] else 0.0
    out[SAFE_MODE_COLUMN] = 0.0 if ok else 1.0


@kernel
def controller_step_kernel(states, references, arrays, commands, diag):
    """One sample of every member of the batch."""
    scratch = make_step_scratch()
    for b in range(states.shape[0]):
        controller_member_step(b, states, references, arrays, commands, diag, scratch)
