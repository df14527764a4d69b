"""Exception hierarchy. Every message names the thing: which file, which frame, what was expected."""


class ActiveLOError(Exception):
    """Root of every error this package raises on purpose."""


class ConfigError(ActiveLOError):
    """A configuration file, key or value is wrong."""


class DataError(ActiveLOError):
    """Input data (scan, pose file, calib, catalog) is malformed."""


class SelectionError(ActiveLOError):
    """A selection request is infeasible or ill-posed."""


class StorageError(ActiveLOError):
    """Storage or tracking backend is not usable."""
