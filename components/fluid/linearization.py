"""Linearized fluid loads, for the stability and Lyapunov analyses.

Eq. 15 of the paper gives the diagonals of L1 and L2, the nodal aerodynamic
stiffness and damping of linear (enriched) piston theory,

    L1 = γ p_l M_l U_l / (a_l sqrt(M_l² - 1)),   L2 = γ p_l M_l / (a_l sqrt(M_l² - 1)),

so that the linearized load is ``p ≈ p_l + L1 w' + L2 ẇ``. For any model
(higher order, a user's own) the same role is played by the Jacobian of the
pressure with respect to the slope w' and the velocity ẇ at a given state,
from the model's analytic derivative where it has one, by central finite
differences otherwise.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from components.fluid.local_flow import LocalFlow

PressureFunction = Callable[..., np.ndarray]

#: Default finite-difference steps: slope (1) and velocity (m/s). Both move
#: v_n / a by about 3e-7 at RC-19 conditions: small against the O(1e-2)
#: kinematics, large against the ~1e-16 relative round-off of p ~ 5e4 Pa.
DEFAULT_STEPS = (1.0e-7, 1.0e-4)


def piston_L1_L2(local: LocalFlow) -> tuple[np.ndarray, np.ndarray]:
    """Diagonals of L1 and L2 of Eq. 15 at each node.

    Parameters
    ----------
    local : LocalFlow
        Local flow at the N nodes (freestream values for classical theory).

    Returns
    -------
    L1 : ndarray, shape (N,)
        dp/dw' of linear piston theory, in Pa.
    L2 : ndarray, shape (N,)
        dp/dẇ of linear piston theory, in Pa s/m.
    """
    L2 = local.gamma * local.p * local.mach / (local.a * np.sqrt(local.mach**2 - 1.0))
    return L2 * local.U, L2


def finite_difference_jacobian(
    pressure: PressureFunction,
    w: np.ndarray | None,
    dwdx: np.ndarray,
    dwdt: np.ndarray,
    steps: tuple[float, float] = DEFAULT_STEPS,
    full: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Central finite-difference Jacobian of ``pressure`` in w' and ẇ.

    Parameters
    ----------
    pressure : callable
        ``pressure(w, dwdx, dwdt) -> p`` with arrays of shape (..., N).
    w, dwdx, dwdt : ndarray, shape (..., N)
        State at which to differentiate (m, 1, m/s); ``w`` may be None for a
        model that does not read it (passed on as None).
    steps : (float, float)
        Perturbations of the slope and of the velocity.
    full : bool
        ``False``: perturb all nodes at once and return the diagonals, which is
        exact for local models (each node's pressure depends on that node's
        kinematics only, as in piston theory). ``True``: perturb one node at a
        time and return the full (N, N) matrices ``J[i, j] = dp_i / d(.)_j``
        (no batch dimensions), for a model that is not local.

    Returns
    -------
    dp_dslope, dp_dvel : ndarray
        Shape (..., N), or (N, N) with ``full=True``.
    """
    dwdx, dwdt = np.asarray(dwdx, dtype=float), np.asarray(dwdt, dtype=float)
    if w is not None:
        w = np.asarray(w, dtype=float)
    hs, hv = steps
    if not full:
        dslope = (pressure(w, dwdx + hs, dwdt) - pressure(w, dwdx - hs, dwdt)) / (2.0 * hs)
        dvel = (pressure(w, dwdx, dwdt + hv) - pressure(w, dwdx, dwdt - hv)) / (2.0 * hv)
        return dslope, dvel
    if dwdx.ndim != 1:
        raise ValueError("full=True takes one state (arrays of shape (N,))")
    n = dwdx.shape[0]
    # One batched call per direction: row k of the batch perturbs node k.
    eye = np.eye(n)
    wb = None if w is None else np.broadcast_to(w, (n, n))
    sb = np.broadcast_to(dwdx, (n, n))
    vb = np.broadcast_to(dwdt, (n, n))
    jac_s = (pressure(wb, sb + hs * eye, vb) - pressure(wb, sb - hs * eye, vb)) / (2.0 * hs)
    jac_v = (pressure(wb, sb, vb + hv * eye) - pressure(wb, sb, vb - hv * eye)) / (2.0 * hv)
    return jac_s.T.copy(), jac_v.T.copy()


def jacobian(
    model: Any,
    w: np.ndarray,
    dwdx: np.ndarray,
    dwdt: np.ndarray,
    method: str = "auto",
) -> tuple[np.ndarray, np.ndarray]:
    """Nodal Jacobian ``(dp/dw', dp/dẇ)`` of any bound fluid model.

    Parameters
    ----------
    model : FluidModel
        A model after ``bind``.
    w, dwdx, dwdt : ndarray, shape (..., N)
        State (m, 1, m/s).
    method : {"auto", "analytic", "fd"}
        ``"auto"`` uses the model's own ``jacobian`` (analytic for the piston
        models) and finite differences for a model that has none; ``"fd"``
        forces finite differences.

    Returns
    -------
    dp_dslope, dp_dvel : ndarray, shape (..., N)
        In Pa and Pa s/m.
    """
    if method not in ("auto", "analytic", "fd"):
        raise ValueError(f"method must be 'auto', 'analytic' or 'fd', got {method!r}")
    own = getattr(model, "jacobian", None)
    if method == "fd" or (method == "auto" and own is None):
        return finite_difference_jacobian(model.pressure, w, dwdx, dwdt)
    if own is None:
        raise ValueError(f"model {type(model).__name__} has no jacobian method")
    return own(w, dwdx, dwdt)


def linear_coefficients(model: Any, n_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """L1 and L2 (Eq. 15 generalized) of any bound model: its Jacobian at rest.

    For the piston models this equals :func:`piston_L1_L2` of their local flow.

    Parameters
    ----------
    model : FluidModel
        A model after ``bind``.
    n_nodes : int
        Number of nodes N it was bound to.

    Returns
    -------
    L1, L2 : ndarray, shape (N,)
        In Pa and Pa s/m.
    """
    zero = np.zeros(n_nodes)
    return jacobian(model, zero, zero, zero)
