"""Errors of frame and tactile sources."""


class SourceError(RuntimeError):
    """A frame or tactile source that cannot be opened or read."""


class CameraFault(SourceError):
    """A camera that stalls, drops too many frames or delivers stale frames."""
