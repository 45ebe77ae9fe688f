"""Fast Newmark-beta/Newton kernel: the C step of ``csrc/rom_kernel.c`` through ctypes.

The C source is compiled on first use with the system C compiler (``$CC``, else
``cc``, ``gcc`` or ``clang``; ``-O3 -fPIC -shared -march=native``, or portable
code without ``-march=native`` when ``PANEL_COSIM_PORTABLE=1``) into a per-user
cache directory keyed by the hash of the sources, the flags, the platform and,
for a native build, the CPU model and flags (a cached build needs no compiler):
``$PANEL_COSIM_CACHE``, else ``$XDG_CACHE_HOME/panel-cosim``, else
``~/.cache/panel-cosim``. The same C file is the model of the structural FMU.

The kernel implements exactly the algorithm and the Newton criterion of
:mod:`components.structure.newmark` (see there), with K3 stored
symmetric-packed over its distinct monomials. :class:`FastNewmark` has the
interface of :class:`~components.structure.newmark.NewmarkNewton`,
:class:`FastEnergyNewmark` that of the energy-conserving
:class:`~components.structure.newmark.EnergyNewmark` (``rk_step_ec``);
:class:`BatchNewmark` advances B independent parameter points (each its own
tau and load) in one call, with either scheme.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import operator
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import weakref
from pathlib import Path
from typing import Any

import numpy as np

from components.errors import (
    ConvergenceError,
    NonFiniteError,
    PanelCosimError,
    SetupError,
    SimulationError,
)
from components.structure.newmark import (
    DEFAULT_DT,
    DEFAULT_MAX_ITER,
    DEFAULT_TOL,
    SCHEMES,
    NewmarkBase,
)
from components.structure.rom import Rom

log = logging.getLogger(__name__)

CSRC = Path(__file__).with_name("csrc")
SOURCES = ("rom_kernel.c", "rom_surface.c", "rom_kernel.h")
CFLAGS = ("-std=c99", "-O3", "-fPIC", "-shared")
NATIVE = ("-march=native",)

RK_OK, RK_ERR_ARG, RK_ERR_NOMEM, RK_ERR_NONFINITE = 0, 1, 2, 3
RK_ERR_CONVERGENCE, RK_ERR_SINGULAR, RK_ERR_LOAD = 4, 5, 6

_MSG_LEN = 512
_dp = ctypes.POINTER(ctypes.c_double)


class CompilerError(PanelCosimError):
    """No C compiler, or the kernel failed to compile."""


class _Rom(ctypes.Structure):
    _fields_ = [
        ("n", ctypes.c_int),
        ("n_thermal", ctypes.c_int),
        ("M", _dp),
        ("K1", _dp),
        ("Kth", _dp),
        ("K2", _dp),
        ("K3", _dp),
        ("Fth", _dp),
        ("alpha_d", ctypes.c_double),
        ("beta_d", ctypes.c_double),
    ]


class _Options(ctypes.Structure):
    _fields_ = [
        ("dt", ctypes.c_double),
        ("beta", ctypes.c_double),
        ("gamma", ctypes.c_double),
        ("tol", ctypes.c_double),
        ("max_iter", ctypes.c_int),
    ]


class _Report(ctypes.Structure):
    _fields_ = [
        ("iterations", ctypes.c_int),
        ("increment", ctypes.c_double),
        ("residual", ctypes.c_double),
    ]


LOAD_FN = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_int, _dp, _dp, _dp, _dp, _dp)


def cache_dir() -> Path:
    """Where compiled kernels live (``PANEL_COSIM_CACHE`` overrides)."""
    env = os.environ.get("PANEL_COSIM_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "panel-cosim"


def _compiler() -> str:
    for cand in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cand and shutil.which(cand):
            return cand
    raise CompilerError(
        "no C compiler found (tried $CC, cc, gcc, clang): install one (e.g. apt install gcc) "
        "or use kernel='reference'"
    )


def _cpu_identity() -> str:
    """What a ``-march=native`` build depends on: the CPU model and its flags."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return f"{platform.machine()} {platform.processor()}"
    keep = [ln for ln in text.splitlines() if ln.startswith(("model name", "flags", "Features"))]
    return "\n".join(sorted(set(keep))) or platform.machine()


def _build(cc: str, flags: tuple[str, ...], out: Path, sources: list[Path]) -> str | None:
    """Compile into ``out`` atomically; the compiler's stderr on failure."""
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=out.parent)
    os.close(fd)
    cmd = [cc, *flags, *(str(p) for p in sources), "-o", tmp, "-lm"]
    log.info("compiling %s: %s", out.name, " ".join(cmd))
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        os.unlink(tmp)
        return proc.stderr or f"exit status {proc.returncode}"
    os.replace(tmp, out)  # atomic: concurrent builders never see a half-written library
    return None


def library_path() -> Path:
    """Compile the kernel if needed and return the shared library's path.

    The build is tuned for this CPU (``-march=native``; the cache key includes
    the CPU model and flags, so a shared cache directory stays correct) unless
    ``PANEL_COSIM_PORTABLE=1`` is set or the compiler rejects it.
    """
    return compiled_library("rom_kernel", [CSRC / n for n in SOURCES])


def compiled_library(stem: str, files: list[Path]) -> Path:
    """Compile the C ``files`` (``.c`` compiled, headers hashed) into one shared
    library in :func:`cache_dir` if needed and return its path.

    The policy of the ROM kernel: ``-march=native`` unless
    ``PANEL_COSIM_PORTABLE=1`` or the compiler rejects it, cache keyed by the
    sources, flags, platform and CPU; :class:`CompilerError` without a compiler
    (unless a portable build is cached) or when compiling fails.
    """
    sources = b"".join(p.read_bytes() for p in files)
    cfiles = [p for p in files if p.suffix == ".c"]
    candidates = [] if os.environ.get("PANEL_COSIM_PORTABLE") == "1" else [CFLAGS + NATIVE]
    candidates.append(CFLAGS)
    paths = []
    for flags in candidates:
        # keyed by what the binary depends on; a build found here needs no compiler
        h = hashlib.sha256(sources)
        h.update(" ".join((*flags, sys.platform, platform.machine())).encode())
        if NATIVE[0] in flags:
            h.update(_cpu_identity().encode())
        paths.append((flags, cache_dir() / f"{stem}-{h.hexdigest()[:16]}.so"))
    if paths[0][1].exists():
        return paths[0][1]
    try:
        cc = _compiler()
    except CompilerError:
        for _, out in paths[1:]:
            if out.exists():  # no compiler: a portable build made earlier will do
                return out
        raise
    errors = []
    for flags, out in paths:
        if out.exists():
            return out
        err = _build(cc, flags, out, cfiles)
        if err is None:
            return out
        errors.append(f"{' '.join(flags)}: {err}")
    names = ", ".join(str(p) for p in cfiles)
    raise CompilerError(f"compiling {names} failed:\n" + "\n".join(errors))


_LIB: ctypes.CDLL | None = None


def library() -> ctypes.CDLL:
    """The loaded kernel library (compiled on first use)."""
    global _LIB
    if _LIB is None:
        lib = ctypes.CDLL(str(library_path()))
        vp, ip, sz, cp = ctypes.c_void_p, ctypes.c_int, ctypes.c_size_t, ctypes.c_char_p
        lib.rk_model_create.restype = vp
        lib.rk_model_create.argtypes = [ctypes.POINTER(_Rom), cp, sz]
        lib.rk_model_free.restype = None
        lib.rk_model_free.argtypes = [vp]
        lib.rk_work_size.restype = sz
        lib.rk_work_size.argtypes = [vp]
        lib.rk_work_size_batch.restype = sz
        lib.rk_work_size_batch.argtypes = [vp, ip]
        lib.rk_internal_force.restype = ip
        lib.rk_internal_force.argtypes = [vp] * 6 + [cp, sz]
        lib.rk_initial_acceleration.restype = ip
        lib.rk_initial_acceleration.argtypes = [vp] * 7 + [cp, sz]
        lib.rk_step.restype = ip
        lib.rk_step.argtypes = [vp] * 11 + [cp, sz]
        lib.rk_step_batch.restype = ip
        lib.rk_step_batch.argtypes = [vp, vp, ip] + [vp] * 11 + [cp, sz]
        lib.rk_step_ec.restype = ip
        lib.rk_step_ec.argtypes = lib.rk_step.argtypes
        lib.rk_step_ec_batch.restype = ip
        lib.rk_step_ec_batch.argtypes = lib.rk_step_batch.argtypes
        # rom_surface.c: the structural component's load projection and outputs
        lib.rs_load.restype = None
        lib.rs_load.argtypes = [ip, ip] + [vp] * 4
        lib.rs_outputs.restype = None
        lib.rs_outputs.argtypes = [ip, ip] + [vp] * 5
        lib.rs_step.restype = ip
        lib.rs_step.argtypes = [vp] * 11 + [cp, sz, ip, ip] + [vp] * 6
        lib.rs_step_ec.restype = ip
        lib.rs_step_ec.argtypes = lib.rs_step.argtypes
        lib.rs_step_batch.restype = ip
        lib.rs_step_batch.argtypes = [vp, vp, ip] + [vp] * 13 + [cp, sz, ip, ip] + [vp] * 4 + [ip]
        lib.rs_step_ec_batch.restype = ip
        lib.rs_step_ec_batch.argtypes = lib.rs_step_batch.argtypes
        _LIB = lib
    return _LIB


def _ptr(a: np.ndarray | None) -> int | None:
    return None if a is None else a.ctypes.data


def _vp(a: np.ndarray) -> ctypes.c_void_p:
    return ctypes.c_void_p(a.ctypes.data)


class KernelModel:
    """A ROM packed for the C kernel (owns the ``rk_model``).

    Parameters
    ----------
    rom : Rom
    """

    def __init__(self, rom: Rom) -> None:
        self.lib = lib = library()
        self.rom = rom
        self.n = rom.n_modes
        self.n_thermal = rom.n_thermal
        keep = [
            np.ascontiguousarray(x, dtype=np.float64)
            for x in (rom.M, rom.K1, rom.Kth, rom.K2, rom.K3, rom.Fth)
        ]
        c = _Rom(
            self.n,
            self.n_thermal,
            *(x.ctypes.data_as(_dp) for x in keep),
            float(rom.alpha_d),
            float(rom.beta_d),
        )
        msg = ctypes.create_string_buffer(_MSG_LEN)
        handle = lib.rk_model_create(ctypes.byref(c), msg, _MSG_LEN)
        if not handle:
            raise SetupError("rom", msg.value.decode())
        self.handle = ctypes.c_void_p(handle)
        self._finalizer = weakref.finalize(self, lib.rk_model_free, handle)
        self.work = np.zeros(lib.rk_work_size(self.handle))
        self.msg = msg

    def work_for_batch(self, B: int) -> np.ndarray:
        return np.zeros(self.lib.rk_work_size_batch(self.handle, B))

    def internal_force(
        self, q: np.ndarray, tau: np.ndarray, tangent: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """``f(q; tau)`` (and ``df/dq`` if ``tangent``), computed by the C kernel."""
        q = np.ascontiguousarray(q, dtype=np.float64)
        tau = np.ascontiguousarray(tau, dtype=np.float64)
        f = np.empty(self.n)
        Kt = np.empty((self.n, self.n)) if tangent else None
        st = self.lib.rk_internal_force(
            self.handle, _ptr(tau), _ptr(q), _ptr(f), _ptr(Kt), _ptr(self.work), self.msg, _MSG_LEN
        )
        self.check(st)
        return (f, Kt) if tangent else f

    def initial_acceleration(
        self, tau: np.ndarray, F: np.ndarray, q: np.ndarray, v: np.ndarray
    ) -> np.ndarray:
        """``M^-1 (F - D v - f(q; tau))``, by the C kernel."""
        a = np.empty(self.n)
        st = self.lib.rk_initial_acceleration(
            self.handle,
            _ptr(np.ascontiguousarray(tau, dtype=np.float64)),
            _ptr(np.ascontiguousarray(F, dtype=np.float64)),
            _ptr(np.ascontiguousarray(q, dtype=np.float64)),
            _ptr(np.ascontiguousarray(v, dtype=np.float64)),
            _ptr(a),
            _ptr(self.work),
            self.msg,
            _MSG_LEN,
        )
        self.check(st)
        return a

    def check(self, status: int, residual: float = float("nan")) -> None:
        """Raise the project exception for a non-zero kernel status."""
        if status == RK_OK:
            return
        text = self.msg.value.decode(errors="replace")
        if status in (RK_ERR_CONVERGENCE, RK_ERR_SINGULAR):
            raise ConvergenceError(text, residual=residual)
        if status == RK_ERR_NONFINITE:
            raise NonFiniteError(text)
        raise SimulationError(f"ROM kernel error {status}: {text}")


def _options(dt: float, beta: float, gamma: float, tol: float, max_iter: int) -> _Options:
    return _Options(dt, beta, gamma, tol, max_iter)


class FastNewmark(NewmarkBase):
    """The C kernel behind the :class:`~components.structure.newmark.NewmarkBase` books.

    Same parameters and behaviour as
    :class:`~components.structure.newmark.NewmarkNewton`. ``q``, ``v`` and
    ``a`` are the live state buffers (updated in place each step; copy them to
    keep a value).
    """

    def __init__(self, rom: Rom, tau: np.ndarray, **kwargs: Any) -> None:
        n = rom.n_modes
        self._buf = np.zeros((3, n))
        self._kernel = KernelModel(rom)
        self._tau_buf = np.zeros(rom.n_thermal)
        self._report = _Report()
        self._load_error: BaseException | None = None
        super().__init__(rom, tau, **kwargs)
        self._opts = _options(self.dt, self.beta, self.gamma, self.tol, self.max_iter)
        self._cb = LOAD_FN(self._load_trampoline) if self.load is not None else None
        self._F = np.zeros(n)
        self._shape = (n,)
        k = self._kernel
        self._call = k.lib.rk_step_ec if self.scheme == "energy" else k.lib.rk_step
        # ctypes objects built once: a call converts nothing
        self._args = (
            k.handle,
            ctypes.byref(self._opts),
            _vp(self._tau_buf),
            _vp(self._F),
            self._cb,
            None,
            _vp(self._buf[0]),
            _vp(self._buf[1]),
            _vp(self._buf[2]),
            _vp(k.work),
            ctypes.byref(self._report),
            k.msg,
            ctypes.c_size_t(_MSG_LEN),
        )

    # live state: the kernel writes these buffers in place
    q = property(lambda self: self._buf[0], lambda self, x: np.copyto(self._buf[0], x))
    v = property(lambda self: self._buf[1], lambda self, x: np.copyto(self._buf[1], x))
    a = property(lambda self: self._buf[2], lambda self, x: np.copyto(self._buf[2], x))

    def _set_tau(self, tau: np.ndarray) -> None:
        np.copyto(self._tau_buf, tau)

    def _set_dt(self, dt: float) -> None:
        if hasattr(self, "_opts"):
            self._opts.dt = dt

    def _initial_acceleration(self, F: np.ndarray) -> np.ndarray:
        if self.load is not None:
            G, _, _ = (np.asarray(x, dtype=np.float64) for x in self.load(self.q, self.v))
            F = F + G
        return self._kernel.initial_acceleration(self._tau_buf, F, self.q, self.v)

    def _load_trampoline(self, ctx, point, q, v, G, dGq, dGv) -> int:  # noqa: ANN001
        n = self.n
        try:
            g, gq, gv = self.load(
                np.ctypeslib.as_array(q, (n,)).copy(), np.ctypeslib.as_array(v, (n,)).copy()
            )
            np.ctypeslib.as_array(G, (n,))[:] = g
            np.ctypeslib.as_array(dGq, (n, n))[:] = gq
            np.ctypeslib.as_array(dGv, (n, n))[:] = gv
        except BaseException as exc:  # reported to the caller after the C step returns
            self._load_error = exc
            return 1
        return 0

    def step(self, F: np.ndarray | None = None) -> None:
        """Advance ``t -> t + dt`` under the end-of-step load ``F`` (shape (n,));
        as :meth:`NewmarkBase.step`, with the per-call Python work kept minimal."""
        if F is None:
            self._F.fill(0.0)
        else:
            if getattr(F, "shape", None) != self._shape:
                F = np.asarray(F)
                if F.shape != self._shape:
                    raise SetupError("integrator.F", f"must have shape ({self.n},), got {F.shape}")
            self._F[:] = F
        self.step_buffered()

    @property
    def state_buffer(self) -> np.ndarray:
        """The live state, shape (3, n): rows q, v, a (read it, do not write)."""
        return self._buf

    @property
    def load_buffer(self) -> np.ndarray:
        """The kernel's load array, shape (n,): write ``F`` here and call
        :meth:`step_buffered` to advance without a copy."""
        return self._F

    def step_buffered(self) -> None:
        """:meth:`step` under the load already in :attr:`load_buffer`."""
        try:
            self.last_iterations = self._kernel_step()
        except (ConvergenceError, NonFiniteError) as exc:
            raise self._located(exc) from None
        self.t += self.dt
        self.n_steps += 1

    def _step_impl(self, F: np.ndarray) -> int:
        self._F[:] = F
        return self._kernel_step()

    def _kernel_step(self) -> int:
        st = self._call(*self._args)
        if st:
            self._raise_status(st)
        return self._report.iterations

    def _raise_status(self, st: int) -> None:
        """Raise what a non-zero ``rk_step`` status means (unlocated)."""
        if st == RK_ERR_LOAD and self._load_error is not None:
            exc, self._load_error = self._load_error, None
            raise exc
        self._kernel.check(st, self._report.residual)


class FastEnergyNewmark(FastNewmark):
    """The energy-conserving scheme (``rk_step_ec``) behind the same books.

    Same parameters and behaviour as
    :class:`~components.structure.newmark.EnergyNewmark` (the numpy reference
    it is tested against); ``beta`` and ``gamma`` must be 1/4 and 1/2.
    """

    scheme = "energy"


class SurfaceStep:
    """A :class:`FastNewmark` step fused with the surface side of the
    structural component (``csrc/rom_surface.c``): one C call computes the
    modal load ``F = negT @ p + Fpc``, takes the Newton step and evaluates the
    kinematics on the nodes.

    Parameters
    ----------
    integ : FastNewmark
        The integrator (its live buffers are used in place).
    negT : ndarray, shape (n, N)
        ``-T``, C-contiguous.
    Fpc : ndarray, shape (n,)
        Cavity part of the load, ``T @ 1 * p_c`` (the caller may update it in place).
    phi, phix : ndarray, shape (n, N)
        Mode shapes and their x-derivatives on the nodes, C-contiguous.

    Notes
    -----
    Write the pressure (Pa, (N,)) into :attr:`p`, call :meth:`step`; the
    result is in :attr:`out`, shape (3N + 2n,): ``w, dwdx, dwdt, q, qdot``
    (overwritten by the next call: copy it). :meth:`outputs` fills
    :attr:`out` from the current state with the same arithmetic, and
    :meth:`load` computes the load of :attr:`p` alone (bit for bit the step's).
    """

    def __init__(
        self,
        integ: FastNewmark,
        negT: np.ndarray,
        Fpc: np.ndarray,
        phi: np.ndarray,
        phix: np.ndarray,
    ) -> None:
        n, N = negT.shape
        for name, a, shape in (
            ("negT", negT, (n, N)),
            ("Fpc", Fpc, (n,)),
            ("phi", phi, (n, N)),
            ("phix", phix, (n, N)),
        ):
            if a.shape != shape or a.dtype != np.float64 or not a.flags.c_contiguous:
                raise SetupError(f"surface.{name}", f"must be C-contiguous float64 {shape}")
        if integ.n != n:
            raise SetupError("surface.negT", f"has {n} modes, the integrator {integ.n}")
        self.integ = integ
        self.p = np.zeros(N)
        self.out = np.zeros(3 * N + 2 * n)
        self._keep = (negT, Fpc, phi, phix)  # the C side holds raw pointers
        lib = integ._kernel.lib
        ni, Ni = ctypes.c_int(n), ctypes.c_int(N)
        surf = (_vp(negT), _vp(Fpc), _vp(self.p), _vp(phi), _vp(phix), _vp(self.out))
        self._call = lib.rs_step_ec if integ.scheme == "energy" else lib.rs_step
        self._args = (*integ._args, ni, Ni, *surf)
        self._out_call = lib.rs_outputs
        self._out_args = (
            ni,
            Ni,
            _vp(phi),
            _vp(phix),
            _vp(integ._buf[0]),
            _vp(integ._buf[1]),
            _vp(self.out),
        )
        self._load_call = lib.rs_load
        self._load_head = (ni, Ni, _vp(negT), _vp(Fpc), _vp(self.p))

    def step(self) -> None:
        """Advance the integrator under the load of :attr:`p`; fill :attr:`out`."""
        integ = self.integ
        st = self._call(*self._args)
        if st:
            try:
                integ._raise_status(st)
            except (ConvergenceError, NonFiniteError) as exc:
                raise integ._located(exc) from None
        integ.last_iterations = integ._report.iterations
        integ.t += integ.dt
        integ.n_steps += 1

    def outputs(self) -> None:
        """Fill :attr:`out` from the integrator's current state."""
        self._out_call(*self._out_args)

    def load_args(self, F: np.ndarray) -> tuple:
        """Arguments of ``rs_load``: the load of :attr:`p` into ``F`` ((n,); keep it alive)."""
        return (*self._load_head, _vp(F))


class BatchNewmark:
    """B independent ROM points advanced together by one C call per step.

    Parameters
    ----------
    rom : Rom
        The ROM shared by all points.
    tau : array_like, shape (B, nT)
        Thermal coordinates of each point.
    dt, beta, gamma, tol, max_iter : see :class:`~components.structure.newmark.NewmarkBase`.
    q0, v0 : array_like, shape (B, n), optional
        Initial modal displacements and velocities (zero by default).
    F0 : array_like, shape (B, n), optional
        Loads at ``t0`` for the consistent initial accelerations.
    t0 : float
        Initial time, s (shared by all points).
    scheme : {"newmark", "energy"}
        Newmark-beta (``rk_step_batch``) or the energy-conserving scheme
        (``rk_step_ec_batch``, average acceleration only).

    Notes
    -----
    A step is all or nothing: if any point fails, every point is restored to
    the start of the step and :class:`ConvergenceError` / :class:`NonFiniteError`
    names the first failed point; ``status`` holds every point's kernel status
    and ``iterations`` their Newton counts. There is no state-dependent load
    here (use :class:`FastNewmark` with ``load`` for that).
    """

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
        component: str = "structure",
        scheme: str = "newmark",
    ) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise SetupError("integrator.dt", f"must be finite and > 0, got {dt}")
        if scheme not in SCHEMES:
            raise SetupError("integrator.scheme", f"unknown scheme {scheme!r}; allowed: {SCHEMES}")
        if scheme == "energy" and (beta != 0.25 or gamma != 0.5):
            raise SetupError(
                "integrator.beta",
                "the energy-conserving scheme is average acceleration only "
                f"(beta = 0.25, gamma = 0.5), got beta={beta}, gamma={gamma}",
            )
        self.scheme = scheme
        if not (np.isfinite(tol) and tol > 0) or int(max_iter) < 1:
            raise SetupError("integrator.tol", f"tol > 0 and max_iter >= 1 needed, got {tol}")
        self.rom = rom
        self.n = n = rom.n_modes
        tau = np.array(tau, dtype=np.float64, ndmin=2)
        if tau.ndim != 2 or tau.shape[1] != rom.n_thermal or tau.shape[0] < 1:
            raise SetupError(
                "integrator.tau", f"must have shape (B, {rom.n_thermal}), got {tau.shape}"
            )
        if not np.all(np.isfinite(tau)):
            raise SetupError("integrator.tau", "contains NaN or infinite values")
        self.B = B = tau.shape[0]
        self.tau = np.ascontiguousarray(tau)
        self.dt, self.beta, self.gamma = float(dt), float(beta), float(gamma)
        self.tol, self.max_iter = float(tol), int(max_iter)
        self.component = component
        self.t = float(t0)
        self.n_steps = 0
        self._state = np.zeros((3, B, n))
        self._backup = np.empty_like(self._state)
        for k, (name, value) in enumerate((("q0", q0), ("v0", v0))):
            if value is not None:
                self._state[k] = self._points(name, value)
        F0v = np.zeros((B, n)) if F0 is None else self._points("F0", F0)
        self._kernel = kern = KernelModel(rom)
        for p in range(B):
            self._state[2, p] = kern.initial_acceleration(
                self.tau[p], F0v[p], self._state[0, p], self._state[1, p]
            )
        self.status = np.zeros(B, dtype=np.intc)
        self.iterations = np.zeros(B, dtype=np.intc)
        self._failed = ctypes.c_int(-1)
        self._work = kern.work_for_batch(B)
        self._opts = _options(self.dt, self.beta, self.gamma, self.tol, self.max_iter)
        self._call = kern.lib.rk_step_ec_batch if scheme == "energy" else kern.lib.rk_step_batch
        self._F = np.zeros((B, n))
        self._args = (
            kern.handle,
            ctypes.byref(self._opts),
            ctypes.c_int(B),
            _vp(self.tau),
            _vp(self._F),
            None,
            None,
            _vp(self._state[0]),
            _vp(self._state[1]),
            _vp(self._state[2]),
            _vp(self._work),
            _vp(self.status),
            _vp(self.iterations),
            ctypes.byref(self._failed),
            kern.msg,
            ctypes.c_size_t(_MSG_LEN),
        )

    def _points(self, name: str, value: Any) -> np.ndarray:
        a = np.array(value, dtype=np.float64)
        if a.shape != (self.B, self.n):
            raise SetupError(
                f"integrator.{name}", f"must have shape ({self.B}, {self.n}), got {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise SetupError(f"integrator.{name}", "contains NaN or infinite values")
        return a

    @property
    def q(self) -> np.ndarray:
        """Live modal displacements, shape (B, n)."""
        return self._state[0]

    @property
    def v(self) -> np.ndarray:
        """Live modal velocities, shape (B, n), 1/s."""
        return self._state[1]

    @property
    def a(self) -> np.ndarray:
        """Live modal accelerations, shape (B, n), 1/s^2."""
        return self._state[2]

    def step(self, F: np.ndarray | None = None) -> None:
        """Advance every point ``t -> t + dt`` under its load ``F[p]`` (shape (B, n))."""
        if F is None:
            self._F.fill(0.0)
        else:
            F = np.asarray(F)
            if F.shape != (self.B, self.n):
                raise SetupError(
                    "integrator.F", f"must have shape ({self.B}, {self.n}), got {F.shape}"
                )
            self._F[:] = F
        np.copyto(self._backup, self._state)
        st = self._call(*self._args)
        if st:
            np.copyto(self._state, self._backup)
            p = self._failed.value
            text = self._kernel.msg.value.decode(errors="replace")
            kw = dict(step=self.n_steps, time=self.t, component=f"{self.component}[point {p}]")
            if st in (RK_ERR_CONVERGENCE, RK_ERR_SINGULAR):
                raise ConvergenceError(text, residual=float("nan"), **kw)
            if st == RK_ERR_NONFINITE:
                raise NonFiniteError(text, **kw)
            raise SimulationError(f"ROM kernel error {st}: {text}", **kw)
        self.t += self.dt
        self.n_steps += 1

    def get_state(self) -> dict[str, Any]:
        """Snapshot (copies), restores bit for bit."""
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
        for k, name in enumerate(("q", "v", "a")):
            self._state[k] = self._points(f"state.{name}", state[name])
        tau = np.asarray(state["tau"], dtype=np.float64)
        if tau.shape != self.tau.shape:
            raise SetupError("integrator.state.tau", f"must have shape {self.tau.shape}")
        np.copyto(self.tau, tau)
        self.t = float(state["t"])
        self.n_steps = int(state["n_steps"])


_INTEG = operator.attrgetter("_integ")


class BatchStep:
    """One C call advancing several :class:`FastNewmark` integrators that share a
    ROM, with their surface loads and outputs (the batched path of
    ``StructureComponent.step_batch``).

    ``rs_step_batch`` (``csrc/rom_surface.c``) gathers the members' states
    (B, n), computes every member's load as its ``rs_load`` does, steps them
    with ``rk_step_batch`` (the same per-point code as ``rk_step``) and, only if
    every point succeeded, writes the outputs of all members field by field
    (each field one contiguous (B, ...) array, which goes on the wire as is)
    and scatters the states back: bit for bit the members' single fused steps,
    with the shared surface matrices read once per block of members instead of
    once per member.
    """

    _cache: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

    def __init__(self, members: list) -> None:
        self.members = members
        integs = [m._integ for m in members]
        self.integs = integs
        B, n = len(members), integs[0].n
        k = integs[0]._kernel
        self.kernel = k
        self.B, self.N, self.n = B, members[0].N, n
        self.tau = np.zeros((B, integs[0].rom.n_thermal))
        self.F = np.zeros((B, n))
        self.state = np.zeros((3, B, n))
        self.status = np.zeros(B, dtype=np.intc)
        self.iterations = np.zeros(B, dtype=np.intc)
        self.failed = ctypes.c_int(-1)
        self.work = k.work_for_batch(B)
        self.opts = _Options()
        ctypes.pointer(self.opts)[0] = integs[0]._opts
        # the members' live buffers, read and written in place by the C call
        # (they are never reallocated: set_state and p_c changes copy into them)
        ptrs = ctypes.c_void_p * B
        self._states = ptrs(*(integ._buf.ctypes.data for integ in integs))
        self._taus = ptrs(*(integ._tau_buf.ctypes.data for integ in integs))
        self._Fpcs = ptrs(*(m._Fpc.ctypes.data for m in members))
        surface = members[0]._surface
        negT, _, phi, phix = surface._keep
        lib = k.lib
        self._call = lib.rs_step_ec_batch if integs[0].scheme == "energy" else lib.rs_step_batch
        self._out = (ctypes.c_void_p * 5)()
        self._head = (
            k.handle,
            ctypes.byref(self.opts),
            ctypes.c_int(B),
            self._states,
            self._taus,
            self._Fpcs,
        )
        self._tail = (
            _vp(self.tau),
            _vp(self.F),
            _vp(self.state[0]),
            _vp(self.state[1]),
            _vp(self.state[2]),
            _vp(self.work),
            _vp(self.status),
            _vp(self.iterations),
            ctypes.byref(self.failed),
            k.msg,
            ctypes.c_size_t(_MSG_LEN),
            ctypes.c_int(n),
            ctypes.c_int(self.N),
            _vp(negT),
            _vp(phi),
            _vp(phix),
            self._out,
        )

    @classmethod
    def cached(cls, members: list) -> BatchStep | None:
        """The batch built for exactly these members and integrators, if any."""
        cached = cls._cache.get(members[0])
        if (
            cached is not None
            and cached.members == list(members)  # identity per element: no __eq__
            and cached.integs == list(map(_INTEG, members))
        ):
            return cached
        return None

    @classmethod
    def of(cls, members: list) -> BatchStep:
        """The (cached) batch for this list of members."""
        cached = cls.cached(members)
        if cached is None:
            cached = cls(list(members))
            cls._cache[members[0]] = cached
        return cached

    def step(self, t: float, dt: float, inputs: Any, outputs: Any = None) -> dict[str, np.ndarray]:
        """One step of every member; ``outputs``: the fields the caller uses (None:
        all). Without ``"w"`` in them, ``w`` is neither computed nor returned;
        every other field has the same bits either way."""
        members, integs = self.members, self.integs
        B, N, n = self.B, self.N, self.n
        p = inputs["p"]
        if (
            type(p) is not np.ndarray
            or p.dtype != np.float64
            or not p.flags.c_contiguous
            or not p.flags.aligned  # np.frombuffer at a wire offset may be unaligned
        ):
            p = np.asarray(p)
            if p.shape == (B, N) and (
                np.issubdtype(p.dtype, np.floating) or np.issubdtype(p.dtype, np.integer)
            ):
                p = np.require(p, np.float64, ("C", "A"))  # copies unless so already
        if p.shape != (B, N) or p.dtype != np.float64:
            if p.shape != (B, N):
                text = f"input 'p' must have shape ({B}, {N}), got {p.shape}"
            else:
                text = f"input 'p' must be a float array, got dtype {p.dtype}"
            raise SimulationError(text, step=integs[0].n_steps, time=t, component=members[0].name)
        pcs = inputs.get("p_c")
        if pcs is not None:
            for b, m in enumerate(members):
                pc = m._checked(pcs[b], "p_c", (1,), t)[0]
                if pc != m._p_c:
                    if not np.isfinite(pc):
                        raise NonFiniteError(
                            "input 'p_c' is NaN or infinite",
                            step=integs[b].n_steps,
                            time=t,
                            component=m.name,
                        )
                    m._set_p_c(float(pc))
        for integ in integs:
            if integ.dt != dt:
                integ.set_dt(dt)
        self.opts.dt = integs[0]._opts.dt
        # fresh outputs per step, one array per field: results a caller keeps
        # are never overwritten, and each field is contiguous (it goes on the
        # wire as is)
        buf = np.empty(3 * B * N + 2 * B * n)
        BN, Bn = B * N, B * n
        out = [buf[i * BN : (i + 1) * BN].reshape(B, N) for i in range(3)]
        out += [buf[3 * BN + i * Bn : 3 * BN + (i + 1) * Bn].reshape(B, n) for i in range(2)]
        base = buf.ctypes.data
        for i, off in enumerate((0, BN, 2 * BN, 3 * BN, 3 * BN + Bn)):
            self._out[i] = base + 8 * off
        want_w = outputs is None or "w" in outputs
        st = self._call(*self._head, p.ctypes.data, *self._tail, int(want_w))
        if st:
            self._raise(st, p, t)
        t1 = float(t) + integs[0].dt
        for integ, its in zip(integs, self.iterations.tolist(), strict=True):
            integ.last_iterations = its
            integ.t = t1
            integ.n_steps += 1
        fields = {"w": out[0], "dwdx": out[1], "dwdt": out[2], "q": out[3], "qdot": out[4]}
        if not want_w:
            del fields["w"]
        return fields

    def _raise(self, st: int, p: np.ndarray, t: float) -> None:
        """The error of the first failed member (no member has advanced)."""
        b = self.failed.value
        m, integ = self.members[b], self.integs[b]
        if st == RK_ERR_NONFINITE and not np.all(np.isfinite(p[b])):
            text = f"input 'p' is NaN or infinite at {int(np.sum(~np.isfinite(p[b])))} node(s)"
        else:
            text = self.kernel.msg.value.decode(errors="replace")
        kw = dict(step=integ.n_steps, time=float(t), component=m.name)
        if st in (RK_ERR_CONVERGENCE, RK_ERR_SINGULAR):
            raise ConvergenceError(text, residual=float("nan"), **kw)
        if st == RK_ERR_NONFINITE:
            raise NonFiniteError(text, **kw)
        raise SimulationError(f"ROM kernel error {st}: {text}", **kw)
