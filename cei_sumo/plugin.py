"""Kept so that ``from cei_sumo.plugin import CEIPlugin`` goes on working: the plugin is
:mod:`cei_sumo.control.plugin`, and this name is the same module object."""

import sys

from .control import plugin as _plugin

sys.modules[__name__] = _plugin
