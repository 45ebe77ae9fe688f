"""Newmark-beta time integration of the Eq. 11 ROM with Newton-Raphson subiterations.

    M q'' + D q' + f(q; tau) = F + G(q, q')

``f`` is the internal force of :mod:`components.structure.forces`, ``D`` the
Rayleigh damping of Eq. 12, ``F`` a load given per step (the modal aero load
``T @ (p_c - p)`` at the end of the step) and ``G`` an optional load that
depends on the state, evaluated inside the Newton iteration (the monolithic
coupling scheme passes the linearized fluid through it).

Scheme: Newmark-beta, by default the average acceleration rule (beta = 1/4,
gamma = 1/2: implicit, unconditionally stable, second order, no numerical
damping), dt = 1e-5 s (section 5.3). The unknown is ``q_{n+1}``:

    a_{n+1} = (q_{n+1} - q_n) / (beta dt^2) - v_n / (beta dt) - (1/(2 beta) - 1) a_n
    v_{n+1} = v_n + dt ((1 - gamma) a_n + gamma a_{n+1})

starting from the constant-acceleration predictor ``q_n + dt v_n + dt^2 a_n / 2``.

Newton convergence (the stated norm): iterate until the last increment
satisfies ``max|dq| <= tol * max(max|q_{n+1}|, max|q_n|)`` (default tol = 1e-10;
the increment is applied, so with quadratic convergence the accepted iterate is
at round-off). The Newton matrix ``c0 M + c1 D + df/dq - dG/dq - c1 dG/dv``
(``c0 = 1/(beta dt^2)``, ``c1 = gamma/(beta dt)``) is re-evaluated and
re-factorized at every iterate, except after an increment already below
``sqrt(tol)`` (relative): the last, terminal iteration then reuses the
factorization, which changes the converged result by far less than tol
(``c0 M`` dominates the matrix, and the tangent moved by a relative
``sqrt(tol)``), and saves the tangent evaluation.

A step that has not met the criterion after ``max_iter`` increments raises
:class:`~components.errors.ConvergenceError` with the step, the time and the
last residual ``max|R|``; the state is left at the start of the failed step.
The C kernel (:mod:`components.structure.kernel`) implements the same
algorithm and criterion.

Energy-conserving option (:class:`EnergyNewmark`, ``scheme = "energy"``):
the same average-acceleration kinematics with a discrete-gradient internal
force (Gonzalez 1996; Simo and Tarnow 1992),

    q1 = q0 + dt (v0 + v1) / 2
    M (v1 - v0) / dt + D (v0 + v1) / 2 + fbar(q0, q1) = (P0 + F + G(q1, v1)) / 2
    fbar = (f(q0) + 4 f((q0 + q1) / 2) + f(q1)) / 6

Simpson's rule integrates the cubic ``f`` exactly along the segment, so
``fbar.(q1 - q0) = V(q1) - V(q0)`` when ``f = grad V``: the energy
``v.M.v/2 + V(q)`` changes per step by exactly the work of the loads and of
the damping, ``dt (P0 + F + G1)/2 . vbar - dt vbar.D.vbar`` with
``vbar = (v0 + v1)/2``. ``P0``, the load at the start of the step, is the one
the consistent acceleration carries (``P0 = M a0 + D v0 + f(q0)``); after the
step ``a`` is again the consistent ``M^-1 (F + G1 - D v1 - f(q1))``. For a
linear force it is Newmark. Same Newton criterion, tangent policy and errors.

The integrator classes follow ``scipy.integrate.OdeSolver``: the base class
keeps the books (state, time, step count, checks, snapshots) and a subclass
implements ``_step_impl``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.linalg import lu_factor, lu_solve

from components.errors import ConvergenceError, NonFiniteError, SetupError
from components.structure.forces import ModalForce
from components.structure.rom import Rom

Load = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
"""``load(q, v) -> (G, dG/dq, dG/dv)``: shapes (n,), (n, n), (n, n)."""

DEFAULT_DT = 1e-5
DEFAULT_TOL = 1e-10
DEFAULT_MAX_ITER = 20
SCHEMES = ("newmark", "energy")
"""Time-integration schemes: Newmark-beta, and the energy-conserving one."""


class NewmarkBase:
    """Books of a Newmark-beta/Newton integrator of one ROM point.

    Subclass contract:

    1. ``_step_impl(F)`` advances ``self.q, self.v, self.a`` (float64 arrays,
       shape (n,), updated in place or rebound) from ``self.t`` to
       ``self.t + self.dt`` under the end-of-step load ``F`` (shape (n,),
       float64, contiguous) and returns the number of Newton increments.
    2. On failure it leaves the state untouched and raises
       :class:`ConvergenceError` or :class:`NonFiniteError`; ``step`` fills in
       the step index, time and component.
    3. ``_set_tau(tau)`` updates whatever the subclass caches for ``tau``;
       ``_initial_acceleration(F)`` returns ``M^-1 (F + G - D v - f(q))``.

    Parameters
    ----------
    rom : Rom
        The ROM.
    tau : array_like, shape (nT,)
        Thermal coordinates (see :meth:`Rom.tau`).
    dt : float
        Time step, s.
    q0, v0 : array_like, shape (n,), optional
        Initial modal displacement (1) and velocity (1/s); zero by default.
    F0 : array_like, shape (n,), optional
        Load at ``t0``, used for the consistent initial acceleration.
    t0 : float
        Initial time, s.
    beta, gamma : float
        Newmark parameters (1/4, 1/2: average acceleration).
    tol : float
        Relative Newton increment tolerance (see the module docstring).
    max_iter : int
        Maximum Newton increments per step.
    load : callable, optional
        State-dependent extra load ``load(q, v) -> (G, dG/dq, dG/dv)``
        (shapes (n,), (n, n), (n, n); 1/s^2, 1/s^2, 1/s). Called at each
        Newton iterate; the energy scheme calls it once more at the converged
        ``(q1, v1)`` for the consistent end-of-step acceleration, so it must
        be a pure function of ``(q, v)`` (no per-call side effects).
    component : str
        Name used in error messages.
    """

    scheme = "newmark"
    """Which of :data:`SCHEMES` the subclass integrates."""

    def __init__(
        self,
        rom: Rom,
        tau: np.ndarray,
        *,
        dt: float = DEFAULT_DT,
        q0: np.ndarray | None = None,
        v0: np.ndarray | None = None,
        F0: np.ndarray | None = None,
        t0: float = 0.0,
        beta: float = 0.25,
        gamma: float = 0.5,
        tol: float = DEFAULT_TOL,
        max_iter: int = DEFAULT_MAX_ITER,
        load: Load | None = None,
        component: str = "structure",
    ) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise SetupError("integrator.dt", f"must be finite and > 0, got {dt}")
        if not (np.isfinite(beta) and beta > 0 and np.isfinite(gamma)):
            raise SetupError("integrator.beta", f"beta must be > 0, got beta={beta}, gamma={gamma}")
        if self.scheme == "energy" and (beta != 0.25 or gamma != 0.5):
            raise SetupError(
                "integrator.beta",
                "the energy-conserving scheme is average acceleration only "
                f"(beta = 0.25, gamma = 0.5), got beta={beta}, gamma={gamma}",
            )
        if not (np.isfinite(tol) and tol > 0):
            raise SetupError("integrator.tol", f"must be finite and > 0, got {tol}")
        if int(max_iter) < 1:
            raise SetupError("integrator.max_iter", f"must be >= 1, got {max_iter}")
        self.rom = rom
        self.n = rom.n_modes
        self.dt = float(dt)
        self.beta = float(beta)
        self.gamma = float(gamma)
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self.load = load
        self.component = component
        self.tau = self._vector("tau", tau, rom.n_thermal)
        self.q = self._vector("q0", q0, self.n)
        self.v = self._vector("v0", v0, self.n)
        self.t = float(t0)
        self.n_steps = 0
        self.last_iterations = 0
        self._zero = np.zeros(self.n)
        self._set_tau(self.tau)
        F0v = self._vector("F0", F0, self.n)
        self.a = np.ascontiguousarray(self._initial_acceleration(F0v), dtype=np.float64)

    # -- books -------------------------------------------------------------

    def _vector(self, name: str, value: Any, size: int) -> np.ndarray:
        if value is None:
            return np.zeros(size)
        a = np.array(value, dtype=np.float64)
        if a.shape != (size,):
            raise SetupError(f"integrator.{name}", f"must have shape ({size},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise SetupError(f"integrator.{name}", "contains NaN or infinite values")
        return np.ascontiguousarray(a)

    def step(self, F: np.ndarray | None = None) -> None:
        """Advance ``t -> t + dt`` under the end-of-step load ``F``.

        Parameters
        ----------
        F : ndarray, shape (n,), optional
            Modal load at ``t + dt``, in 1/s^2 (per unit modal mass); zero if None.

        Raises
        ------
        ConvergenceError
            Newton did not converge; the state stays at ``t``.
        NonFiniteError
            ``F`` (or a load callback) is NaN or infinite.
        """
        if F is None:
            F = self._zero
        elif type(F) is not np.ndarray or F.dtype != np.float64 or not F.flags.c_contiguous:
            F = np.ascontiguousarray(F, dtype=np.float64)
        if F.shape != (self.n,):
            raise SetupError("integrator.F", f"must have shape ({self.n},), got {F.shape}")
        try:
            self.last_iterations = self._step_impl(F)
        except (ConvergenceError, NonFiniteError) as exc:
            raise self._located(exc) from None
        self.t += self.dt
        self.n_steps += 1

    def _located(self, exc: ConvergenceError | NonFiniteError) -> Exception:
        """``exc`` again, with this integrator's step, time and component."""
        kw = dict(step=self.n_steps, time=self.t, component=self.component)
        if isinstance(exc, ConvergenceError):
            message = exc.message
            suffix = f" (residual {exc.residual:.3e})"  # ConvergenceError appends it
            if message.endswith(suffix):
                message = message[: -len(suffix)]
            return ConvergenceError(message, residual=exc.residual, **kw)
        return NonFiniteError(exc.message, **kw)

    def set_dt(self, dt: float) -> None:
        """Change the time step (s) for the following steps."""
        dt = float(dt)
        if not (np.isfinite(dt) and dt > 0):
            raise SetupError("integrator.dt", f"must be finite and > 0, got {dt}")
        self.dt = dt
        self._set_dt(dt)

    def _set_dt(self, dt: float) -> None:
        """Hook for subclasses that cache dt."""

    def set_tau(self, tau: np.ndarray) -> None:
        """Change the thermal coordinates at the current time ``t``.

        The thermal load steps at ``t``; the external load that the state
        carries, ``F + G = M a + D v + f(q; tau)``, does not. So ``a`` is made
        consistent with the new ``tau``: ``a += M^-1 (f(q; tau_old) - f(q;
        tau))`` (1/s^2). Without it the energy scheme, which recovers the
        start-of-step load from ``a``, would see a spurious load
        ``f(q; tau) - f(q; tau_old)``.

        Parameters
        ----------
        tau : array_like, shape (nT,)
            New thermal coordinates (see :meth:`Rom.tau`).
        """
        new = self._vector("tau", tau, self.rom.n_thermal)
        rom, old = self.rom, self.tau
        # f is affine in tau: f(q; new) - f(q; old) needs only Kth and Fth
        df = (rom.linear_stiffness(new) - rom.linear_stiffness(old)) @ self.q - (
            rom.thermal_force(new) - rom.thermal_force(old)
        )
        self.a = self.a - np.linalg.solve(rom.M, df)
        self.tau = new
        self._set_tau(self.tau)

    def get_state(self) -> dict[str, Any]:
        """Snapshot: copies of q, v, a, tau and t, n_steps (restores bit for bit)."""
        return {
            "q": self.q.copy(),
            "v": self.v.copy(),
            "a": self.a.copy(),
            "tau": self.tau.copy(),
            "t": self.t,
            "n_steps": self.n_steps,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a snapshot taken by :meth:`get_state`."""
        q = self._vector("state.q", state["q"], self.n)
        v = self._vector("state.v", state["v"], self.n)
        a = self._vector("state.a", state["a"], self.n)
        # the snapshot's a is consistent with its tau: no adjustment
        self.tau = self._vector("state.tau", state["tau"], self.rom.n_thermal)
        self._set_tau(self.tau)
        np.copyto(self.q, q)
        np.copyto(self.v, v)
        np.copyto(self.a, a)
        self.t = float(state["t"])
        self.n_steps = int(state["n_steps"])

    # -- maths, for subclasses --------------------------------------------

    def _set_tau(self, tau: np.ndarray) -> None:
        raise NotImplementedError

    def _initial_acceleration(self, F: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _step_impl(self, F: np.ndarray) -> int:
        raise NotImplementedError


def _check_load(G: np.ndarray, Gq: np.ndarray, Gv: np.ndarray, n: int) -> None:
    if G.shape != (n,) or Gq.shape != (n, n) or Gv.shape != (n, n):
        raise SetupError(
            "integrator.load",
            f"must return shapes ({n},), ({n}, {n}), ({n}, {n}); got "
            f"{G.shape}, {Gq.shape}, {Gv.shape}",
        )
    if not (np.all(np.isfinite(G)) and np.all(np.isfinite(Gq)) and np.all(np.isfinite(Gv))):
        raise NonFiniteError("the state-dependent load returned NaN or infinite values")


class NewmarkNewton(NewmarkBase):
    """Plain numpy reference: full-tensor forces (:class:`ModalForce`), LAPACK solves.

    See :class:`NewmarkBase` for the parameters.
    """

    def _set_tau(self, tau: np.ndarray) -> None:
        self._force = ModalForce(self.rom, tau)
        self._M = self.rom.M
        self._D = self.rom.damping()

    def _newton(
        self,
        system: Callable[[np.ndarray, bool], tuple[np.ndarray, np.ndarray | None, float]],
        x: np.ndarray,
        scale0: float,
    ) -> tuple[np.ndarray, int, float]:
        """Newton on the end-of-step coordinates ``x`` from the predictor.

        ``system(x, refresh)`` gives the residual, the Newton matrix when
        ``refresh`` (else None) and the residual size for error messages. The
        LU is refreshed every iterate except after an increment below
        sqrt(tol) relative (the terminal iteration reuses it). Returns the
        converged ``x``, the iteration count and the last residual size.
        """
        refresh_tol = np.sqrt(self.tol)
        refresh = True
        lu = None
        res = 0.0
        inc = 0.0
        for it in range(1, self.max_iter + 1):
            R, J, res = system(x, refresh)
            if J is not None:
                lu = lu_factor(J, check_finite=False)
                if not np.all(np.isfinite(lu[0])) or np.any(np.diag(lu[0]) == 0.0):
                    raise ConvergenceError(
                        f"singular Newton matrix at iteration {it}", residual=res
                    )
            dq = lu_solve(lu, -R, check_finite=False)
            x = x + dq
            if not np.all(np.isfinite(x)):
                raise ConvergenceError(
                    f"Newton iterate became non-finite at iteration {it}", residual=res
                )
            dmax = np.abs(dq).max()
            scale = max(np.abs(x).max(), scale0)
            inc = dmax / scale if scale > 0 else 0.0
            if dmax <= self.tol * scale:
                return x, it, res
            refresh = dmax > refresh_tol * scale
        raise ConvergenceError(
            f"Newton did not converge in {self.max_iter} iterations "
            f"(increment {inc:.3e} > tol {self.tol:.3e})",
            residual=res,
        )

    def _initial_acceleration(self, F: np.ndarray) -> np.ndarray:
        rhs = F - self._D @ self.v - self._force.force(self.q)
        if self.load is not None:
            G, Gq, Gv = (np.asarray(x, dtype=np.float64) for x in self.load(self.q, self.v))
            _check_load(G, Gq, Gv, self.n)
            rhs = rhs + G
        if not np.all(np.isfinite(rhs)):
            raise SetupError("integrator.F0", "initial load or state gives a non-finite force")
        return np.linalg.solve(self._M, rhs)

    def _step_impl(self, F: np.ndarray) -> int:
        if not np.all(np.isfinite(F)):
            raise NonFiniteError("modal load F contains NaN or infinite values")
        dt, beta, gamma = self.dt, self.beta, self.gamma
        c0 = 1.0 / (beta * dt * dt)
        c1 = gamma / (beta * dt)
        b1 = 1.0 / (beta * dt)
        b2 = 1.0 / (2.0 * beta) - 1.0
        q, v, a = self.q, self.v, self.a
        M, D = self._M, self._D
        J0 = c0 * M + c1 * D

        def system(qn: np.ndarray, refresh: bool) -> tuple[np.ndarray, np.ndarray | None, float]:
            an = c0 * (qn - q) - b1 * v - b2 * a
            vn = v + dt * ((1.0 - gamma) * a + gamma * an)
            if refresh:
                f, Kt = self._force.force_and_tangent(qn)
            else:
                f = self._force.force(qn)
            R = M @ an + D @ vn + f - F
            if self.load is not None:
                G, Gq, Gv = (np.asarray(x, dtype=np.float64) for x in self.load(qn, vn))
                _check_load(G, Gq, Gv, self.n)
                R -= G
            J = None
            if refresh:
                J = J0 + Kt
                if self.load is not None:
                    J -= Gq + c1 * Gv
            return R, J, float(np.abs(R).max())

        qn, it, _ = self._newton(system, q + dt * v + 0.5 * dt * dt * a, np.abs(q).max())
        an = c0 * (qn - q) - b1 * v - b2 * a
        self.v = v + dt * ((1.0 - gamma) * a + gamma * an)
        self.a = an
        self.q = qn
        return it


class EnergyNewmark(NewmarkNewton):
    """Energy-conserving average-acceleration scheme, plain numpy reference.

    The discrete-gradient force ``fbar`` of the module docstring replaces
    ``f(q1)`` of :class:`NewmarkNewton`; the unknown is ``q1``, with the exact
    Newton matrix ``2 M/dt^2 + D/dt + (2 Kt(mid) + Kt(q1))/6 - (dG/dq +
    (2/dt) dG/dv)/2``. ``a`` is the consistent acceleration at the end of each
    step. See :class:`NewmarkBase` for the parameters (``beta`` and ``gamma``
    must be 1/4 and 1/2).
    """

    scheme = "energy"

    def _step_impl(self, F: np.ndarray) -> int:
        if not np.all(np.isfinite(F)):
            raise NonFiniteError("modal load F contains NaN or infinite values")
        dt = self.dt
        q0, v0, a0 = self.q, self.v, self.a
        M, D, force = self._M, self._D, self._force
        f0 = force.force(q0)
        P0 = M @ a0 + D @ v0 + f0  # F0 + G0, carried by the consistent acceleration
        J0 = (2.0 / (dt * dt)) * M + D / dt

        def system(q1: np.ndarray, refresh: bool) -> tuple[np.ndarray, np.ndarray | None, float]:
            v1 = 2.0 * (q1 - q0) / dt - v0
            qm = 0.5 * (q0 + q1)
            if refresh:
                fm, Km = force.force_and_tangent(qm)
                f1, K1 = force.force_and_tangent(q1)
            else:
                fm, f1 = force.force(qm), force.force(q1)
            fbar = (f0 + 4.0 * fm + f1) / 6.0
            load = P0 + F
            if self.load is not None:
                G, Gq, Gv = (np.asarray(x, dtype=np.float64) for x in self.load(q1, v1))
                _check_load(G, Gq, Gv, self.n)
                load = load + G
            R = M @ (v1 - v0) / dt + D @ (v0 + v1) / 2.0 + fbar - load / 2.0
            J = None
            if refresh:
                J = J0 + (2.0 * Km + K1) / 6.0
                if self.load is not None:
                    J -= (Gq + (2.0 / dt) * Gv) / 2.0
            # in the units of F, as NewmarkNewton
            return R, J, 2.0 * float(np.abs(R).max())

        q1, it, res = self._newton(system, q0 + dt * v0 + 0.5 * dt * dt * a0, np.abs(q0).max())
        v1 = 2.0 * (q1 - q0) / dt - v0
        rhs = F - D @ v1 - force.force(q1)
        if self.load is not None:
            G, Gq, Gv = (np.asarray(x, dtype=np.float64) for x in self.load(q1, v1))
            _check_load(G, Gq, Gv, self.n)
            rhs = rhs + G
        a1 = np.linalg.solve(M, rhs)
        if not (np.all(np.isfinite(a1)) and np.all(np.isfinite(v1))):
            raise ConvergenceError("the converged state is not finite", residual=res)
        self.q, self.v, self.a = q1, v1, a1
        return it
