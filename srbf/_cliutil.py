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

    def patch(p):
        p.error = error
        for a in getattr(p, "_actions", []):
            if isinstance(getattr(a, "choices", None), dict):
                for sp in a.choices.values():
                    patch(sp)

    patch(parser)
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


def parse_wh(s: str, name: str = "--size"):
    """``'WxH'`` → ``(W, H)`` positive integers."""
    import re

    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(s))
    if not m or int(m.group(1)) < 1 or int(m.group(2)) < 1:
        raise SrbfError(f"{name} must be WIDTHxHEIGHT, got {s!r}")
    return int(m.group(1)), int(m.group(2))


def parse_grid(s: str, name: str = "--grid"):
    """``'TxP'`` → ``(n_theta, n_phi)``."""
    try:
        return parse_wh(s, name)
    except SrbfError:
        raise SrbfError(f"{name} must be N_THETAxN_PHI, got {s!r}") from None
