"""Coupling schemes: how one time step of the coupled fluid-structure system is taken.

Three schemes share one small interface (:class:`CouplingScheme`):

``loose`` (:class:`LooseScheme`, default, section 5.3 of the paper)
    Before each step the fluid is evaluated with the most recent surface
    kinematics (those at ``t_n``); the resulting pressure is handed to the
    structure, which advances ``t_n -> t_n + dt`` under it. One fluid call
    and one structure step per step. The load lags the motion by one step, so
    the scheme is first order in ``dt`` (the structure's Newmark-beta is
    second order on its own).

``implicit`` (:class:`ImplicitScheme`)
    The step is repeated (``get_state``/``set_state``) with the pressure
    evaluated at the end-of-step kinematics until the pressure residual
    ``||p(k_{n+1}(p)) - p|| <= tolerance * ||p||``; the update is relaxed with
    Aitken's dynamic factor. At convergence the step solves the same
    equations as the monolithic scheme.

``monolithic`` (:class:`MonolithicScheme`)
    An in-process reference: the fluid model is evaluated inside the
    structure's Newton iteration through a state-dependent modal load
    ``F(q, v) = T (p_c - p(phi q, phi_x q, phi v))`` and its Jacobian built
    from the fluid model's :meth:`~components.fluid.model.FluidModel.jacobian`.

Each scheme carries the kinematics it will hand to the fluid next, so its
:meth:`~CouplingScheme.get_state` plus the components' states make a
complete checkpoint.

Non-finite values: the components stop a step that produces one (the
structure's Newton iteration, the fluid's pressure check) and the recorder
refuses a non-finite modal state when it flushes (a last line of defence for
a user's component that does not check), naming the first bad step.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from components.contract import Component, Fields, State
from components.errors import ConvergenceError, SimulationError

__all__ = [
    "CouplingScheme",
    "ImplicitScheme",
    "LooseScheme",
    "MonolithicScheme",
    "KINEMATICS",
]

KINEMATICS = ("w", "dwdx", "dwdt", "q", "qdot")
"""Fields the structure returns from ``initialize`` and ``step``."""


def _copy_fields(fields: Fields) -> dict[str, np.ndarray]:
    return {k: np.array(fields[k], dtype=np.float64) for k in KINEMATICS if k in fields}


def _located(exc: SimulationError, step: int, t: float) -> SimulationError:
    """The same error, with the coupled step index and time filled in."""
    if isinstance(exc, ConvergenceError):
        msg = exc.message.rsplit(" (residual", 1)[0]
        return ConvergenceError(
            msg, residual=exc.residual, step=step, time=t, component=exc.component
        )
    return type(exc)(exc.message, step=step, time=t, component=exc.component)


class CouplingScheme(ABC):
    """Base class: keeps the kinematics and the books; subclasses take the step.

    Subclass contract:

    1. ``_advance(t, dt)`` takes one step from ``t`` and returns the
       kinematics after it (``w``, ``dwdx``, ``dwdt``, ``q``, ``qdot``).
    2. ``_extra_state()`` / ``_restore_extra(state)`` carry what the scheme
       needs beyond the kinematics (default: nothing).

    Parameters
    ----------
    kinematics : dict of str to ndarray
        The structure's kinematics at the start (as returned by its ``initialize``).
    """

    name = "scheme"

    def __init__(self, kinematics: Fields) -> None:
        self.kinematics: Fields = _copy_fields(kinematics)
        #: counters: ``steps`` and, for the implicit scheme, ``iterations``
        self.stats: dict[str, Any] = {"steps": 0}

    def advance(self, step: int, t: float, dt: float) -> Fields:
        """Advance the coupled system from ``t`` (s) by ``dt`` (s).

        Parameters
        ----------
        step : int
            Index of this step (completed steps before it), for messages.
        t, dt : float
            Start time and step size, s.

        Returns
        -------
        dict of str to ndarray
            Kinematics at ``t + dt``.

        Raises
        ------
        SimulationError
            Divergence or a non-finite value; carries ``step`` and ``time``.
        """
        try:
            kin = self._advance(t, dt)
        except SimulationError as exc:
            if exc.step is None:
                raise _located(exc, step, t) from exc
            raise
        self.kinematics = kin
        self.stats["steps"] += 1
        return kin

    @abstractmethod
    def _advance(self, t: float, dt: float) -> Fields: ...

    def _extra_state(self) -> State:
        return {}

    def _restore_extra(self, state: State) -> None:
        return None

    def get_state(self) -> State:
        """Kinematics and scheme-specific data, for checkpoints."""
        return {
            "name": self.name,
            "kinematics": {k: np.array(v) for k, v in self.kinematics.items()},
            "extra": self._extra_state(),
        }

    def set_state(self, state: State) -> None:
        """Restore :meth:`get_state`."""
        self.kinematics = _copy_fields(state["kinematics"])
        self._restore_extra(state.get("extra", {}))


class LooseScheme(CouplingScheme):
    """The loosely coupled scheme of section 5.3 (one fluid call, one structure step).

    Parameters
    ----------
    structure, fluid : Component
        Initialized components.
    kinematics : dict of str to ndarray
        Structure kinematics at the start.
    """

    name = "loose"

    def __init__(self, structure: Component, fluid: Component, kinematics: Fields) -> None:
        super().__init__(kinematics)
        self.structure = structure
        self.fluid = fluid

    def _advance(self, t: float, dt: float) -> Fields:
        # the fluid takes the fields it reads from the structure's outputs as they
        # are (all three kinematic fields are there; piston theory ignores w)
        p = self.fluid.step(t, dt, self.kinematics)["p"]
        return self.structure.step(t, dt, {"p": p})

    def advance(self, step: int, t: float, dt: float) -> Fields:
        # the hot path of every run: CouplingScheme.advance with _advance inlined
        try:
            kin = self.structure.step(t, dt, {"p": self.fluid.step(t, dt, self.kinematics)["p"]})
        except SimulationError as exc:
            if exc.step is None:
                raise _located(exc, step, t) from exc
            raise
        self.kinematics = kin
        self.stats["steps"] += 1
        return kin


class ImplicitScheme(CouplingScheme):
    """Strong coupling by sub-iterations with Aitken relaxation.

    Parameters
    ----------
    structure, fluid : Component
        Initialized components; the structure must support ``get_state`` /
        ``set_state`` (it is rewound between sub-iterations).
    kinematics : dict of str to ndarray
        Structure kinematics at the start.
    tolerance : float
        Convergence when ``||p_new - p|| <= tolerance * ||p_new||`` (2-norm
        over the nodes).
    max_iterations : int
        Sub-iterations per step before :class:`ConvergenceError`.
    aitken : bool
        Aitken's dynamic relaxation (else a constant ``omega0``).
    omega0 : float
        The first (or constant) relaxation factor, 0 < omega0 <= 1.
    """

    name = "implicit"

    def __init__(
        self,
        structure: Component,
        fluid: Component,
        kinematics: Fields,
        *,
        tolerance: float = 1e-8,
        max_iterations: int = 50,
        aitken: bool = True,
        omega0: float = 0.5,
    ) -> None:
        super().__init__(kinematics)
        self.structure = structure
        self.fluid = fluid
        self.tolerance = float(tolerance)
        self.max_iterations = int(max_iterations)
        self.aitken = bool(aitken)
        self.omega0 = float(omega0)
        self._p: np.ndarray | None = None  # converged pressure of the last step
        self.stats["iterations"] = 0

    def _pressure(self, t: float, dt: float, kin: Fields) -> np.ndarray:
        p = self.fluid.step(t, dt, {"w": kin["w"], "dwdx": kin["dwdx"], "dwdt": kin["dwdt"]})["p"]
        return np.array(p, dtype=np.float64)

    def _advance(self, t: float, dt: float) -> Fields:
        start = self.structure.get_state()
        # Predictor: the converged end-of-step pressure of the previous step,
        # i.e. the pressure at the current kinematics (the loose scheme's load).
        p = self._p if self._p is not None else self._pressure(t, dt, self.kinematics)
        omega = self.omega0
        r_old: np.ndarray | None = None
        res = math.inf
        for it in range(1, self.max_iterations + 1):
            kin = self.structure.step(t, dt, {"p": p})
            p_new = self._pressure(t + dt, dt, kin)
            r = p_new - p
            res = float(np.linalg.norm(r))
            if res <= self.tolerance * float(np.linalg.norm(p_new)):
                self._p = p_new
                self.stats["iterations"] += it
                return _copy_fields(kin)
            if not math.isfinite(res):
                break
            if self.aitken and r_old is not None:
                dr = r - r_old
                denom = float(dr @ dr)
                if denom > 0.0:
                    omega = -omega * float(r_old @ dr) / denom
            r_old = r
            p = p + omega * r
            self.structure.set_state(start)
        raise ConvergenceError(
            f"implicit coupling did not converge in {self.max_iterations} sub-iterations",
            residual=res,
            component="scheme",
        )

    def _extra_state(self) -> State:
        return {} if self._p is None else {"p": self._p.copy()}

    def _restore_extra(self, state: State) -> None:
        self._p = np.array(state["p"]) if "p" in state else None


class MonolithicScheme(CouplingScheme):
    """Fluid inside the structure's Newton iteration (in-process reference).

    Parameters
    ----------
    integrator
        A :class:`components.structure.newmark.NewmarkNewton`-like object built
        on the ROM with a state-dependent load (see :func:`modal_aero_load`);
        its ``step(None)`` advances one step of its own ``dt``; it exposes ``q``,
        ``v`` and ``get_state``/``set_state``.
    rom : Rom
        The ROM (for the surface kinematics ``phi q``, ``phi_x q``, ``phi qdot``).
    kinematics : dict of str to ndarray
        Structure kinematics at the start.
    """

    name = "monolithic"

    def __init__(self, integrator: Any, rom: Any, kinematics: Fields) -> None:
        super().__init__(kinematics)
        self.integrator = integrator
        self.rom = rom

    def _advance(self, t: float, dt: float) -> Fields:
        integ = self.integrator
        integ.step(None)
        q, qdot, rom = integ.q, integ.v, self.rom
        return {
            "w": rom.phi @ q,
            "dwdx": rom.phi_x @ q,
            "dwdt": rom.phi @ qdot,
            "q": q.copy(),
            "qdot": qdot.copy(),
        }

    def _extra_state(self) -> State:
        return {"integrator": self.integrator.get_state()}

    def _restore_extra(self, state: State) -> None:
        self.integrator.set_state(state["integrator"])


def modal_aero_load(rom: Any, model: Any, p_c: float):
    """The state-dependent modal aerodynamic load of a fluid model on a ROM.

    Parameters
    ----------
    rom : Rom
        Mode shapes ``phi``, slopes ``phi_x`` (N, n) and transfer matrix ``T`` (n, N).
    model : FluidModel
        A bound fluid model (``pressure`` and ``jacobian``).
    p_c : float
        Cavity pressure, Pa.

    Returns
    -------
    callable
        ``load(q, v) -> (F, dF/dq, dF/dv)`` with ``F = T (p_c - p)``, shapes
        (n,), (n, n), (n, n); ``dF/dq = -T diag(dp/dw') phi_x`` and
        ``dF/dv = -T diag(dp/dw_dot) phi`` (piston-type models are local and
        do not depend on ``w`` itself).
    """
    phi, phi_x, T = rom.phi, rom.phi_x, rom.T
    pc = float(p_c)

    def load(q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        w, dwdx, dwdt = phi @ q, phi_x @ q, phi @ v
        p = model.pressure(w, dwdx, dwdt)
        dp_ds, dp_dv = model.jacobian(w, dwdx, dwdt)
        F = T @ (pc - p)
        return F, -(T * dp_ds) @ phi_x, -(T * dp_dv) @ phi

    return load
