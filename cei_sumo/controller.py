"""Kept so that ``cei_sumo.controller`` goes on working: the controller core is
:mod:`cei_sumo.control.controller`, and this name is the same module object."""

import sys

from .control import controller as _controller

sys.modules[__name__] = _controller
