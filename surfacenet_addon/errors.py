"""Errors with messages meant for the user.

Anything the user can fix (bad input, missing weights, too large a volume) raises a
subclass of SurfaceNetError; the CLI and the worker print its message, not a traceback.
"""


class SurfaceNetError(Exception):
    """Base class: its message is shown to the user as it is."""

    kind = "error"


class InputError(SurfaceNetError):
    """Cameras, images, volume or options the method cannot use."""

    kind = "input"


class WeightsError(SurfaceNetError):
    """A weights file that is missing, corrupt or does not fit the network."""

    kind = "weights"


class ResourceError(SurfaceNetError):
    """A job that would not fit in memory."""

    kind = "resource"


class Cancelled(SurfaceNetError):
    """The user asked the run to stop."""

    kind = "cancelled"
