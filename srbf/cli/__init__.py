"""The ``srbf`` command line (docs/design.md §5): :mod:`.commands` (the subcommands),
:mod:`.util` (argument parsing, one-line errors, signals, progress bars), shared with
``python -m pipeline``."""
from .commands import build_parser, main

__all__ = ["main", "build_parser"]
