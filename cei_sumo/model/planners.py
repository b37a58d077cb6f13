"""The planner a driver plans with: the class ``planner.solver`` names, built once per process.

:class:`~.planner.Planner` is IPOPT on the full-rate NLP (SPEC section 6), and
:class:`~.stage_planner.StagePlanner` the same NLP in fatrop's stage structure. This module is
the one place that picks between them, so that neither planner module needs the other's name;
``planner.method = "coarse"`` picks :class:`~.coarse_planner.CoarsePlanner` (the fast planner).
"""

from __future__ import annotations

from ..params import STEP_S, DriverParams
from .coarse_planner import CoarsePlanner
from .planner import Planner
from .stage_planner import StagePlanner

PLANNER_OF_SOLVER: dict[str, type[Planner]] = {"ipopt": Planner, "fatrop": StagePlanner}
"""The planner class of each ``planner.solver``."""


PLANNER_OF_METHOD: dict[str, type[Planner]] = {"coarse": CoarsePlanner}
"""The planner class of each ``planner.method`` other than ``full`` (IPOPT only)."""


def planner_class(params: DriverParams) -> type[Planner]:
    """The class of ``params.planner``'s solver and method."""
    pp = params.planner
    if pp.method != "full":
        if pp.solver != "ipopt":
            raise ValueError(f"planner.method: {pp.method!r} needs solver 'ipopt', got {pp.solver!r}")
        return PLANNER_OF_METHOD[pp.method]
    return PLANNER_OF_SOLVER[pp.solver]


def shared_planner(params: DriverParams, step_s: float = STEP_S, n_others: int = 1) -> Planner:
    """The shared planner (:meth:`.Planner.shared`) of the class ``params.planner`` names (:func:`planner_class`)."""
    return planner_class(params).shared(params, step_s, n_others)
