"""All-or-nothing output directories (``srbf decode``, ``srbf export-web``, ``pipeline
import``): the output is written into a hidden sibling ``.NAME.partial-<pid>`` and renamed
into place when complete, so a failure (disk full, Ctrl-C, SIGTERM, a bad input found
half-way) leaves ``-o`` exactly as it was and no partial directory behind.

What may stand at ``-o`` already is decided by the caller before anything is written
(:func:`check_replaceable`): nothing, an empty directory, or a previous output of the same
command (replaced whole).  Anything else — a user's own files — is refused untouched.

A previous output is known by its record: every staged directory gets a ``.srbf-written``
file (JSON) naming the command and each file it wrote with its size and modification
time.  A directory is replaced only when it holds exactly those files, unchanged: a file
a user added (``NOTES.txt``, ``images/NOTES.txt``) or edited since is named in a one-line
refusal, and nothing is touched.
"""
from __future__ import annotations

import json
import os
import shutil

from ._errors import SrbfError
from .io.dataset import DatasetWriter, image_name
from .io.exr import _alive

__all__ = ["staged_dir", "check_replaceable", "holds_dataset", "write_record", "RECORD"]


def holds_dataset(path, manifest: dict) -> bool:
    """True when ``path`` holds a manifest of the dataset ``manifest`` describes (the same
    identity, image names as :class:`~srbf.io.dataset.DatasetWriter` gives them): an earlier
    output of the same import or decode, which a rerun may replace."""
    lights = [{"image": image_name(i), **l} if isinstance(l, dict) else l for i, l in enumerate(manifest.get("lights", []))]
    try:
        with open(os.path.join(os.fspath(path), "manifest.json")) as f:
            old = json.load(f)
    except (OSError, ValueError):
        return False
    return isinstance(old, dict) and DatasetWriter.same_dataset(old, {**manifest, "lights": lights})


RECORD = ".srbf-written"


def _tree(d: str) -> dict:
    """``{relative path: [size, mtime_ns]}`` of every file below ``d`` but the record
    (directories and links as themselves: a link is a foreign file)."""
    out = {}
    for dp, dns, fns in os.walk(d):
        for n in fns + [x for x in dns if os.path.islink(os.path.join(dp, x))]:
            q = os.path.join(dp, n)
            rel = os.path.relpath(q, d)
            if rel == RECORD:
                continue
            st = os.lstat(q)
            out[rel] = [st.st_size, st.st_mtime_ns] if not os.path.islink(q) else ["link"]
    return out


def write_record(d: str, command: str) -> None:
    """The record of what ``command`` wrote into ``d`` (called on the finished directory)."""
    with open(os.path.join(d, RECORD), "w") as f:
        json.dump({"command": command, "files": _tree(d)}, f)


def _record(out: str, command: str):
    """The files an earlier run of ``command`` recorded in ``out``, or None."""
    try:
        with open(os.path.join(out, RECORD)) as f:
            rec = json.load(f)
    except (OSError, ValueError):
        return None
    files = rec.get("files") if isinstance(rec, dict) and rec.get("command") == command else None
    return files if isinstance(files, dict) else None


def _foreign(out: str, files: dict):
    """The first file of ``out`` that is not in the record ``files`` as recorded (added or
    changed since), or None when the directory is exactly the recorded output."""
    now = _tree(out)
    return next((rel for rel in sorted(now) if files.get(rel) != now[rel]), None)


def check_replaceable(out, is_previous, what: str, command: str | None = None) -> None:
    """Refuse ``out`` unless it is absent, an empty directory (removed here, so the staged
    directory can take its name), or exactly an earlier output of ``command`` (its record:
    no file added or changed since) that ``is_previous(out)`` also accepts (e.g. the same
    dataset).  ``what`` names that output in the message."""
    out = os.fspath(out)
    if not os.path.lexists(out):
        return
    if not os.path.isdir(out) or os.path.islink(out):
        raise SrbfError(f"{out}: exists and is not a directory; choose another -o")
    if not os.listdir(out):
        os.rmdir(out)
        return
    if command is not None:
        files = _record(out, command)
        if files is None:  # no record of an earlier run (outputs of srbf before 0.2.0 had none)
            raise SrbfError(f"{out}: directory is not empty and holds no {what} (no {RECORD} record of one); choose another -o")
        rel = _foreign(out, files)
        if rel is not None:
            raise SrbfError(f"{out}: holds {rel}, which no earlier {command} wrote there (or it changed since); "
                            f"nothing was replaced: move it, or choose another -o")
    if not is_previous(out):
        raise SrbfError(f"{out}: directory is not empty and holds no {what}; choose another -o")


def _remove_stale_partials(parent: str, base: str) -> None:
    """Partial directories of ``base`` that a killed run (``kill -9``) left behind."""
    prefix = f".{base}.partial-"
    try:
        names = os.listdir(parent)
    except OSError:
        return
    for n in names:
        head = n[len(prefix):].split(".", 1)[0] if n.startswith(prefix) else ""
        if head.isdigit() and int(head) != os.getpid() and not _alive(int(head)):
            shutil.rmtree(os.path.join(parent, n), ignore_errors=True)


class staged_dir:
    """Context manager yielding a hidden sibling of ``out`` to write into; on success it is
    renamed onto ``out`` (an existing ``out``, already accepted by :func:`check_replaceable`,
    is replaced whole), on any exception it is removed and ``out`` left as it was.

    Errors that name the sibling are rewritten to name ``out``; an ``OSError`` becomes one
    :class:`SrbfError` line naming ``out`` and the reason.
    """

    def __init__(self, out, command: str | None = None):
        self.command = command
        self.out = os.path.abspath(os.fspath(out))
        parent, base = os.path.split(self.out)
        self.tmp = os.path.join(parent, f".{base}.partial-{os.getpid()}")
        self._parent, self._base = parent, base

    def __enter__(self) -> str:
        try:
            os.makedirs(self._parent, exist_ok=True)
        except OSError as e:
            raise SrbfError(f"{self.out}: cannot write ({e.strerror or e})") from None
        _remove_stale_partials(self._parent, self._base)
        shutil.rmtree(self.tmp, ignore_errors=True)
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            try:
                self._commit()
                return False
            except OSError as e:
                exc = e
        shutil.rmtree(self.tmp, ignore_errors=True)
        if isinstance(exc, SrbfError):
            msg = str(exc)
            if self.tmp in msg:
                raise SrbfError(msg.replace(self.tmp, self.out), param=exc.param) from None
            return False
        if isinstance(exc, OSError):
            raise SrbfError(f"{self.out}: cannot write ({exc.strerror or exc})") from None
        return False

    def _commit(self) -> None:
        if self.command is not None:
            write_record(self.tmp, self.command)
        if os.path.lexists(self.out):
            old = self.tmp + ".old"
            os.rename(self.out, old)
            try:
                os.rename(self.tmp, self.out)
            except OSError:
                os.rename(old, self.out)  # put the previous output back
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(self.tmp, self.out)
