"""The planner a driver plans with: the class ``planner.solver`` names, built once per process.

:class:`~.planner.Planner` is IPOPT on the full-rate NLP (SPEC section 6), and
:class:`~.stage_planner.StagePlanner` the same NLP in fatrop's stage structure. This module is
the one place that picks between them, so that neither planner module needs the other's name.
"""

from __future__ import annotations

from ..params import STEP_S, DriverParams
from .planner import Planner
from .stage_planner import StagePlanner

PLANNER_OF_SOLVER: dict[str, type[Planner]] = {"ipopt": Planner, "fatrop": StagePlanner}
"""The planner class of each ``planner.solver``."""


def shared_planner(params: DriverParams, step_s: float = STEP_S, n_others: int = 1) -> Planner:
    """The shared planner (:meth:`.Planner.shared`) of the class ``params.planner.solver`` names."""
    return PLANNER_OF_SOLVER[params.planner.solver].shared(params, step_s, n_others)
