"""Command-line plumbing shared by ``srbf`` and ``python -m pipeline``: one-line errors,
exit status 2 on bad input (3 when a backend is missing), values that start with a
minus sign, argument types and progress bars."""
from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
import signal
import sys
import threading
import warnings

import numpy as np

from ._errors import BackendError, SrbfError

__all__ = ["run_cli", "int_in", "float_in", "positive_float", "progress_bar", "join_negative_values", "strict_json", "print_json"]


class _ArgError(Exception):
    pass


# a value that argparse would take for an option: '-0.45,0.35,0.82', '-1', '-.5:0,0,1:20'
_NEGATIVE_VALUE = re.compile(r"-\.?\d")


def join_negative_values(parser: argparse.ArgumentParser, argv):
    """Write ``--opt -0.45,0.35,0.82`` as ``--opt=-0.45,0.35,0.82`` for every option that
    takes one value, so a value may start with a minus sign with or without ``=``
    (argparse alone reads it as an unknown option)."""
    takes_value = set()

    def collect(p):
        for a in p._actions:
            if a.option_strings and a.nargs is None and not isinstance(a, (argparse._StoreConstAction, argparse._CountAction)):
                takes_value.update(s for s in a.option_strings if s.startswith("--"))
            if isinstance(a, argparse._SubParsersAction):
                for sp in a.choices.values():
                    collect(sp)

    collect(parser)
    out, i = [], 0
    argv = list(argv)
    while i < len(argv):
        tok = argv[i]
        if tok in takes_value and i + 1 < len(argv) and _NEGATIVE_VALUE.match(argv[i + 1]):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def run_cli(parser, fn, argv=None) -> int:
    """Parse ``argv`` and run ``fn(args)``; user mistakes print ``prog: error: …`` and return 2,
    a missing compute backend returns 3."""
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
        args = parser.parse_args(join_negative_values(parser, sys.argv[1:] if argv is None else argv))
    except _ArgError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    # the command's log lines go to the stderr of this run (main() may be called many times in
    # one process, each with its own sys.stderr: a test, a notebook); the handler, the root
    # level and the SIGTERM handler are put back as they were on the way out
    root = logging.getLogger()
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(name)s: %(message)s"))
    level = root.level
    root.addHandler(handler)
    root.setLevel(logging.DEBUG if getattr(args, "verbose", False) else logging.INFO)
    logging.getLogger("distributed").setLevel(logging.WARNING)
    old_term = None
    if threading.current_thread() is threading.main_thread():
        old_term = signal.signal(signal.SIGTERM, _terminate)  # like Ctrl-C: temporaries are removed on the way out
    # warnings (numpy's RuntimeWarnings on the way to an error, above all) are held back:
    # shown after a command that succeeds, dropped when it ends in its one-line error
    caught = warnings.catch_warnings(record=True)
    held = caught.__enter__()
    ok = False
    try:
        rc = int(fn(args) or 0)
        ok = True
        return rc
    except BrokenPipeError:
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 1
    except (SrbfError, BackendError, OSError) as e:  # any operating-system error: one line naming the path and the reason
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        param = getattr(e, "param", None)
        if param:  # the library names its parameter; a command line user knows the flag
            flag = "--" + param.replace("_", "-")
            msg = flag + msg[len(param):] if msg.startswith(param) else f"{msg} ({flag})"
        if isinstance(e, OSError) and e.filename:
            msg = f"{e.filename}: {e.strerror}"
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 3 if isinstance(e, BackendError) else 2
    except KeyboardInterrupt as e:
        return _interrupted(prog, e)
    except Exception as e:  # drjit re-raises a Ctrl-C/SIGTERM inside a kernel as a RuntimeError caused by it
        cause = _interrupt_in(e)
        if cause is None:
            raise
        return _interrupted(prog, cause)
    finally:
        caught.__exit__(None, None, None)
        if ok:
            for w in held:
                warnings.showwarning(w.message, w.category, w.filename, w.lineno)
        root.removeHandler(handler)
        root.setLevel(level)
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


def _interrupt_in(e: BaseException):
    """The KeyboardInterrupt (Ctrl-C or :class:`Terminated`) an exception was raised from, if any."""
    seen = set()
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return e
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return None


def _interrupted(prog: str, e: KeyboardInterrupt) -> int:
    term = isinstance(e, Terminated)
    print(f"{prog}: {'terminated' if term else 'interrupted'}", file=sys.stderr)
    return 143 if term else 130


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C's KeyboardInterrupt so that the same clean-up runs."""


def _terminate(signum, frame):
    raise Terminated()


def _ranged(name: str, lo, hi, cast, what: str):
    def parse(s):
        try:
            v = cast(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be {what}, got {s!r}") from None
        if not (math.isfinite(v) and lo <= v <= hi):
            raise argparse.ArgumentTypeError(f"{name} must be {what} in {lo:g}..{hi:g}, got {s!r}")
        return v

    return parse


def int_in(name: str, lo: int, hi: int):
    """An argparse type: an integer in ``lo..hi``."""
    return _ranged(name, lo, hi, int, "an integer")


def float_in(name: str, lo: float, hi: float):
    """An argparse type: a finite number in ``[lo, hi]``."""
    return _ranged(name, lo, hi, float, "a finite number")


def strict_json(obj):
    """``obj`` with every non-finite float (NaN, ±Infinity) replaced by None, numpy scalars
    and arrays made plain, so that ``json.dumps(..., allow_nan=False)`` writes strict JSON."""
    if isinstance(obj, dict):
        return {str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if hasattr(obj, "tolist") and not isinstance(obj, (str, bytes)):
        return strict_json(obj.tolist())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    return obj


def print_json(obj) -> None:
    """Strict JSON on stdout (null where a figure is not finite)."""
    print(json.dumps(strict_json(obj), allow_nan=False, default=str))


def positive_float(s) -> float:
    """An argparse type: a positive finite number."""
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {s!r}") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive finite number, got {s!r}")
    return v


class _NoBar:
    def update(self, n=1):
        pass

    def close(self):
        pass

    def set_postfix_str(self, s):
        pass


def progress_bar(total, desc, unit: str = "img"):
    """A tqdm bar on stderr, or a silent stand-in where tqdm (an extra) is not installed."""
    try:
        from tqdm import tqdm
    except ImportError:
        return _NoBar()
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True, disable=None)


def bytes_arg(v: str) -> int:
    """``4G``, ``512M``, ``1.5G``, ``300000000``: bytes (K, M, G, T are powers of 1024)."""
    t = str(v).strip().upper().removesuffix("B").removesuffix("I")
    mult = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}.get(t[-1:], 1)
    try:
        n = float(t[:-1] if mult > 1 else t) * mult
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a size in bytes (e.g. 4G, 512M): {v!r}") from None
    if not (np.isfinite(n) and n >= 64 << 20):
        raise argparse.ArgumentTypeError(f"must be at least 64M, got {v!r}")
    if n > 1 << 50:  # a petabyte: beyond any machine, and beyond what sizes are computed in
        raise argparse.ArgumentTypeError(f"must be at most 1024T, got {v!r}")
    return int(n)
