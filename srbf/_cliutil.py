"""Shared command-line plumbing: one-line errors and exit status 2 on bad input."""
from __future__ import annotations

import logging
import os
import sys

from ._errors import SrbfError


class _ArgError(Exception):
    pass


def run_cli(parser, fn, argv=None) -> int:
    """Parse ``argv`` and run ``fn(args)``; user mistakes print ``prog: error: …`` and return 2."""
    prog = parser.prog

    def error(message):  # argparse would print the whole usage; keep it to one line
        raise _ArgError(message)

    parser.error = error
    for a in getattr(parser, "_actions", []):
        for sp in getattr(a, "choices", {}).values() if isinstance(getattr(a, "choices", None), dict) else []:
            sp.error = error
    try:
        args = parser.parse_args(argv)
    except _ArgError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.DEBUG if getattr(args, "verbose", False) else logging.INFO, format="%(name)s: %(message)s", stream=sys.stderr)
    logging.getLogger("distributed").setLevel(logging.WARNING)
    try:
        return int(fn(args) or 0)
    except (SrbfError, FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        if isinstance(e, OSError) and e.filename:
            msg = f"{e.filename}: {e.strerror}"
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 1
