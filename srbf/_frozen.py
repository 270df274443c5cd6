"""Read-only views of parsed JSON: a :class:`Dataset`'s manifest cannot be changed behind
the cached values derived from it (directions, frame, geometry).  They are still ``dict``
and ``list`` (``json.dumps``, ``==`` and ``dict(m)`` work); a copy is an ordinary, mutable
one."""
from __future__ import annotations

import copy

__all__ = ["freeze", "thaw", "FrozenDict", "FrozenList"]


def _refuse(self, *a, **k):
    raise TypeError(f"this {type(self).__name__[6:].lower()} is read-only (a dataset's manifest): copy it to change it")


class FrozenDict(dict):
    __setitem__ = __delitem__ = update = pop = popitem = setdefault = clear = __ior__ = _refuse

    def __reduce__(self):
        return (FrozenDict, (dict(self),))

    def __copy__(self):
        return dict(self)

    def __deepcopy__(self, memo):
        return thaw(self)


class FrozenList(list):
    __setitem__ = __delitem__ = append = extend = insert = pop = remove = clear = sort = reverse = __iadd__ = __imul__ = _refuse

    def __reduce__(self):
        return (FrozenList, (list(self),))

    def __copy__(self):
        return list(self)

    def __deepcopy__(self, memo):
        return thaw(self)


def freeze(x):
    """``x`` (parsed JSON) with every dict and list made read-only."""
    if isinstance(x, dict):
        return FrozenDict({k: freeze(v) for k, v in x.items()})
    if isinstance(x, list):
        return FrozenList(freeze(v) for v in x)
    return x


def thaw(x):
    """An ordinary, mutable deep copy of ``x``."""
    if isinstance(x, dict):
        return {k: thaw(v) for k, v in x.items()}
    if isinstance(x, list):
        return [thaw(v) for v in x]
    return copy.deepcopy(x)
