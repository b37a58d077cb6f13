"""cei-sumo: the Communication-Enabled Interaction (CEI) model of highway merging in SUMO."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("cei-sumo")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"
