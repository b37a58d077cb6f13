"""Array namespaces so that each model formula is written once.

A formula takes ``xp`` (``NUMPY`` or ``CASADI``) and calls ``xp.tanh``, ``xp.erf`` … on its
arguments; the per-step evaluator calls it with numpy arrays, the planner with CasADi
symbols (SPEC section 5: one definition per formula, used numerically and symbolically).
"""

from __future__ import annotations

from types import SimpleNamespace

import casadi as ca
import numpy as np
from scipy.special import erf as _np_erf

NUMPY = SimpleNamespace(
    name="numpy",
    sin=np.sin,
    cos=np.cos,
    tan=np.tan,
    atan=np.arctan,
    atan2=np.arctan2,
    tanh=np.tanh,
    exp=np.exp,
    sqrt=np.sqrt,
    erf=_np_erf,
    fabs=np.abs,
    fmin=np.minimum,
    fmax=np.maximum,
)

CASADI = SimpleNamespace(
    name="casadi",
    sin=ca.sin,
    cos=ca.cos,
    tan=ca.tan,
    atan=ca.atan,
    atan2=ca.atan2,
    tanh=ca.tanh,
    exp=ca.exp,
    sqrt=ca.sqrt,
    erf=ca.erf,
    fabs=ca.fabs,
    fmin=ca.fmin,
    fmax=ca.fmax,
)
