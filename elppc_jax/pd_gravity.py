"""PD control with gravity compensation, the textbook baseline for EL systems (no envelope, no adaptation).

u = G(p) - K2 (p_e' + K1 p_e): a PD law with K_p = K1 K2 and K_d = K2 on the same gains as the paper's
controller, i.e. -K2 times the velocity error x2 = p' - v of the reference velocity v = p_d' - K1 p_e. G(p) is the
gravity of the plant model the controller is given (the simulator passes the scenario's own plant, so this is PD
with exact gravity compensation: a best case for PD). The envelope alpha is not used; nothing keeps the error
inside it, so PD may leave it (the simulator flags that like for any controller).
"""

from __future__ import annotations

from jax import Array

from .controller import ControllerOutput, ControllerState, stateless_output
from .gains import Gains


def pd_gravity_law(p: Array, pdot: Array, pd: Array, pd_dot: Array, alpha: Array, alpha_dot: Array,
                   b_low: Array, gravity: Array, state: ControllerState,
                   gains: Gains) -> tuple[ControllerOutput, ControllerState]:
    """u = G(p) - K2 (p_e' + K1 p_e) (module docstring); no internal states (zero rates)."""
    p_e = p - pd
    v = pd_dot - gains.K1 * p_e
    x2 = pdot - v
    u = gravity - gains.K2 * x2
    return stateless_output(u, v, x2, alpha, p_e, state)
