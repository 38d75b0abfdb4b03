"""PD control with gravity compensation, the textbook baseline for EL systems (no envelope, no adaptation).

u = G(p) - K2 (p_e' + K1 p_e): a PD law with K_p = K1 K2 and K_d = K2 on the same gains as the paper's
controller, i.e. -K2 times the velocity error x2 = p' - v of the reference velocity v = p_d' - K1 p_e. G(p) is the
gravity of the plant model the controller is given (the simulator passes the scenario's own plant, so this is PD
with exact gravity compensation: a best case for PD). The envelope alpha is not used; nothing keeps the error
inside it, so PD may leave it (the simulator flags that like for any controller).
"""

from __future__ import annotations


from ..gains import Gains
from ._base import ControllerOutput, ControllerState, LawInputs, stateless_output


def pd_gravity_law(x: LawInputs, state: ControllerState, gains: Gains) -> tuple[ControllerOutput, ControllerState]:
    """u = G(p) - K2 (p_e' + K1 p_e) (module docstring), joint by joint; no internal states (zero rates)."""
    p, pdot, pd, pd_dot, alpha, gravity = x.p, x.pdot, x.pd, x.pd_dot, x.alpha, x.gravity
    G = gravity()
    n = len(p)
    p_e = [p[i] - pd[i] for i in range(n)]
    v = [pd_dot[i] - gains.K1[i] * p_e[i] for i in range(n)]
    x2 = [pdot[i] - v[i] for i in range(n)]
    u = [G[i] - gains.K2[i] * x2[i] for i in range(n)]
    return stateless_output(u, v, x2, [alpha[i] for i in range(n)], p_e, state)
