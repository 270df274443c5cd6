"""Exception types of the srbf library."""
from __future__ import annotations

__all__ = ["SrbfError", "FormatError", "DatasetError", "BackendError"]


class SrbfError(ValueError):
    """Bad input; the message is one line for the user (the CLIs exit with status 2).

    ``param`` names the argument at fault, as the library calls it (``bpp``,
    ``hold_out``); the command lines put their flag (``--bpp``, ``--hold-out``) in its
    place, so library messages never speak of flags."""

    def __init__(self, message="", param: str | None = None):
        super().__init__(message)
        self.param = param


class DatasetError(SrbfError):
    """A dataset directory is missing, malformed or of an unknown version."""


class FormatError(SrbfError):
    """A ``.srbf`` file is truncated, corrupt or of an unsupported version."""


class BackendError(RuntimeError):
    """A compute backend (drjit's LLVM or CUDA, a Mitsuba variant) is not usable on this
    machine: an environment fault, not bad input (the CLIs exit with status 3)."""
