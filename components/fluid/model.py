"""The small interface every fluid model implements.

A fluid model turns surface kinematics into the flow-side surface pressure,
quasi-steadily, node by node. The fluid component, the linearization and the
ensemble runner only see this interface, so a user's own model (named in the
case file by ``package.module:Class``) plugs in with no change to the project.

A model declares the kinematic fields it reads in its ``reads`` class
attribute, as preCICE's read data or an FMU's inputs: by default all three,
``("w", "dwdx", "dwdt")``; piston theory, which sees the surface only through
``v_n = U w' + ẇ``, declares ``("dwdx", "dwdt")``. The fluid component then
lists only those in its description, and a distributed run sends only those
from the structure each step (at 861 nodes a third less data per exchange).
``dwdx`` and ``dwdt`` are always read (:func:`declared_reads`).

Subclass contract (in the manner of :class:`scipy.integrate.OdeSolver`):

1. ``__init__(self, flow, **options)``: take the
   :class:`~components.fluid.flow.FlowConditions` and the model's options
   from the case file. Reject unknown or invalid options with
   :class:`~components.errors.SetupError`.
2. ``bind(nodes)`` is called once, with the structure's surface nodes
   (m, shape (N, 2)). Precompute everything that does not depend on the
   kinematics there and return the static surface fields: at least ``p_l``
   (Pa, shape (N,), the local static pressure of the undeformed panel) and,
   where the model has it, ``T_aw`` (K, shape (N,)).
3. ``pressure(w, dwdx, dwdt, out=None)`` returns the flow-side pressure
   (Pa). Inputs have shape ``(..., N)``: leading batch dimensions must
   broadcast, because ensemble runs evaluate many cases in one call. ``w`` is
   None from the fluid component when the model does not list ``"w"`` in
   ``reads`` (other callers, such as the linearization, may pass an array,
   which such a model ignores). It must not keep references to its inputs
   and, when ``out`` is given, write the result into it. It is on the hot path
   of every coupled step: keep it free of Python loops and temporaries.
4. ``jacobian(w, dwdx, dwdt)`` returns ``(dp/dw', dp/dẇ)``, each of shape
   ``(..., N)``: the derivative of the pressure at each node with respect to
   the slope and the normal velocity at the same node (piston-type models are
   local). The default here is a central finite difference; override it with
   the analytic derivative where the model has one.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from components.errors import SetupError
from components.fluid.linearization import finite_difference_jacobian

KINEMATICS = ("w", "dwdx", "dwdt")
"""The kinematic fields a fluid model may read, in their canonical order."""
REQUIRED_READS = ("dwdx", "dwdt")
"""The fields every fluid model reads (only ``w`` may be left out)."""


class FluidModel(ABC):
    """Base class of the fluid models (see the module docstring for the contract).

    Attributes
    ----------
    name : str
        Short model name used in logs and provenance.
    reads : tuple of str
        The kinematic fields :meth:`pressure` depends on: a subset of
        ``("w", "dwdx", "dwdt")`` (written in that order) that holds ``dwdx``
        and ``dwdt``. Default: all three. A model that does not list ``"w"`` gets
        ``w=None`` from the fluid component, and a distributed run does not
        send it.
    """

    name: str = "fluid-model"
    reads: tuple[str, ...] = KINEMATICS

    @abstractmethod
    def bind(self, nodes: np.ndarray) -> dict[str, np.ndarray]:
        """Precompute per-node data for the surface nodes.

        Parameters
        ----------
        nodes : ndarray, shape (N, 2)
            Surface node coordinates (x along the flow from the panel's
            leading edge, y across), in m.

        Returns
        -------
        dict of str to ndarray
            Static surface fields: ``p_l`` (Pa, shape (N,)) and optionally
            ``T_aw`` (K, shape (N,)).
        """

    @abstractmethod
    def pressure(
        self,
        w: np.ndarray | None,
        dwdx: np.ndarray,
        dwdt: np.ndarray,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Flow-side surface pressure for the given kinematics.

        Parameters
        ----------
        w : ndarray, shape (..., N), or None
            Displacement, positive into the flow, in m. None from the fluid
            component when ``"w"`` is not in :attr:`reads`.
        dwdx : ndarray, shape (..., N)
            Streamwise slope w', dimensionless.
        dwdt : ndarray, shape (..., N)
            Normal velocity ẇ, in m/s.
        out : ndarray, shape (..., N), optional
            Array to write the result into.

        Returns
        -------
        ndarray, shape (..., N)
            Pressure, in Pa.
        """

    def jacobian(
        self, w: np.ndarray | None, dwdx: np.ndarray, dwdt: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Nodal derivatives ``(dp/dw', dp/dẇ)`` at the given kinematics
        (``w`` as for :meth:`pressure`).

        Returns
        -------
        dp_dslope : ndarray, shape (..., N)
            In Pa (per unit slope).
        dp_dvel : ndarray, shape (..., N)
            In Pa s/m.
        """
        return finite_difference_jacobian(self.pressure, w, dwdx, dwdt)

    def parameters(self) -> dict[str, Any]:
        """The model's options, for provenance records (JSON-serializable)."""
        return {}


def declared_reads(model: Any) -> tuple[str, ...]:
    """The kinematic fields ``model`` reads, checked, in canonical order.

    Parameters
    ----------
    model : FluidModel or any object with the interface
        Its ``reads`` attribute; a model without one (duck typed) reads all
        three fields.

    Returns
    -------
    tuple of str
        A subset of :data:`KINEMATICS`, in that order, holding
        :data:`REQUIRED_READS`.

    Raises
    ------
    SetupError
        ``fluid.model``, naming the model and the offending field: ``reads``
        is not a sequence of names, names a field that is not one of
        :data:`KINEMATICS` (or one twice), or leaves out ``dwdx`` or ``dwdt``.
    """
    who = f"{type(model).__name__}.reads"
    reads = getattr(model, "reads", KINEMATICS)
    if isinstance(reads, str) or not isinstance(reads, (tuple, list)):
        raise SetupError("fluid.model", f"{who} must be a tuple of field names, got {reads!r}")
    for name in reads:
        if name not in KINEMATICS:
            raise SetupError(
                "fluid.model",
                f"{who} names {name!r}, not a field the structure provides; "
                f"a fluid model reads some of {list(KINEMATICS)}",
            )
        if reads.count(name) > 1:
            raise SetupError("fluid.model", f"{who} names {name!r} twice")
    for name in REQUIRED_READS:
        if name not in reads:
            raise SetupError(
                "fluid.model",
                f"{who} = {tuple(reads)!r} leaves out {name!r}: every fluid model reads "
                f"{list(REQUIRED_READS)} (only 'w' may be left out)",
            )
    return tuple(name for name in KINEMATICS if name in reads)
