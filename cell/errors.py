"""The exception hierarchy of the cell.

Every failure a plugin or the core raises is one of these, so the state machine can map it
to the safe state and log its cause.
"""


class CellError(Exception):
    """Base class of every error raised by touch2insert."""


class RecipeError(CellError):
    """A recipe or cell config is unreadable or invalid; the message names file and field."""


class PluginError(CellError):
    """A plugin cannot be found, loaded, or failed while running."""


class PluginNotFoundError(PluginError):
    """No plugin of that name is registered in the entry-point group."""


class DeviceError(PluginError):
    """A device (real or simulated) failed: no answer, bad reply, fault bit."""


class DeviceTimeoutError(DeviceError):
    """A device did not answer within its timeout."""


class GraspLostError(DeviceError):
    """The gripper lost the part it was holding."""


class EstimationError(PluginError):
    """The estimator could not produce a pose (e.g. no hole points survived filtering)."""


class TactileImageError(CellError):
    """A tactile frame has the wrong shape, dtype or scale."""


class EmergencyStop(CellError):
    """An e-stop (or a controlled stop) was requested during the cycle; ``request`` is the
    :class:`cell.estop.StopRequest` that caused it, when known."""

    def __init__(self, message: str, request=None):
        super().__init__(message)
        self.request = request


class ForceLimitError(CellError):
    """The insertion's axial force exceeded the recipe's force limit."""


class InsertionFailed(CellError):
    """The insertion did not reach its depth (missed the chamfer, wedged, jammed)."""


class CycleTimeout(CellError):
    """A state exceeded its time budget."""


class LogError(CellError):
    """A run log cannot be written or read."""
