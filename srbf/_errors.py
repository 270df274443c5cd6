"""Exception types of the srbf library."""

__all__ = ["SrbfError", "FormatError", "DatasetError", "BackendError"]


class SrbfError(ValueError):
    """Bad input; the message is one line for the user (the CLIs exit with status 2)."""


class DatasetError(SrbfError):
    """A dataset directory is missing, malformed or of an unknown version."""


class FormatError(SrbfError):
    """A ``.srbf`` file is truncated, corrupt or of an unsupported version."""


class BackendError(RuntimeError):
    """A compute backend (drjit's LLVM or CUDA, a Mitsuba variant) is not usable on this
    machine: an environment fault, not bad input (the CLIs exit with status 3)."""
