"""Exception types of the srbf library."""

__all__ = ["SrbfError", "FormatError", "DatasetError"]


class SrbfError(ValueError):
    """Bad input or an unusable environment; the message is one line for the user."""


class DatasetError(SrbfError):
    """A dataset directory is missing, malformed or of an unknown version."""


class FormatError(SrbfError):
    """A ``.srbf`` file is truncated, corrupt or of an unsupported version."""
