"""touch2insert cell core: recipes, geometry, plugin contracts, state machine, runner.

The core never imports ``plugins``; plugins are found through entry points.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("touch2insert")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+source"
