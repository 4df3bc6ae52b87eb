"""Compiled kernels, compiled lazily: ``@kernel`` marks a function for numba.

Until the first call of any kernel, a module's name for it is a stand-in; that call imports
numba and puts every pending kernel's dispatcher in place of its stand-in in every module that
holds one (its own, and any that imported it by name), so a kernel calling another finds the
dispatcher among its module's globals when numba compiles it. A command that only parses its
options (``--help``) never imports numba. Kernels are compiled with
``njit(cache=True, nogil=True, error_model="numpy")`` (a division by zero gives inf/NaN as in
NumPy) and cached on disk next to their module (or in ``NUMBA_CACHE_DIR``);
``NUMBA_DISABLE_JIT=1`` runs them as plain Python.

The kernels live beside the models they compute: ``kernels`` (pose Gaussians), ``vehicle_model``
(motion) and ``sensor_model`` (range-bearing observations).
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable
from typing import Any, TypeVar, cast

__all__ = ["dispatcher", "kernel", "public_kernels"]

F = TypeVar("F", bound=Callable[..., Any])

_PENDING: list[tuple[Callable[..., Any], Callable[..., Any]]] = []  # (function, stand-in)
_DISPATCHERS: dict[Callable[..., Any], Any] = {}  # stand-in → numba dispatcher
_MODULES: list[str] = []  # modules that define kernels
_PUBLIC: list[Callable[..., Any]] = []  # stand-ins of the kernels a filter calls
_LOCK = threading.Lock()


def kernel(function: F) -> F:
    """Mark ``function`` as a kernel (public unless its name starts with an underscore)."""

    def first_call(*args: Any) -> Any:
        _install()
        return _DISPATCHERS[first_call](*args)

    first_call.__name__ = function.__name__
    first_call.__qualname__ = function.__qualname__
    first_call.__doc__ = function.__doc__
    first_call.__module__ = function.__module__
    with _LOCK:
        _PENDING.append((function, first_call))
        if function.__module__ not in _MODULES:
            _MODULES.append(function.__module__)
        if not function.__name__.startswith("_"):
            _PUBLIC.append(first_call)
    return cast(F, first_call)


def _install() -> None:
    with _LOCK:
        if not _PENDING:
            return
        import numba

        for function, stand_in in _PENDING:
            jit = numba.njit(cache=True, nogil=True, error_model="numpy")
            _DISPATCHERS[stand_in] = jit(function)
        _PENDING.clear()
        for name in _MODULES:  # the kernels' modules and the names they imported
            namespace = vars(sys.modules[name])
            for key, value in list(namespace.items()):
                try:
                    replacement = _DISPATCHERS.get(value)
                except TypeError:  # an unhashable value: not a stand-in
                    continue
                if replacement is not None:
                    namespace[key] = replacement


def dispatcher(stand_in: Callable[..., Any]) -> Any:
    """The numba dispatcher behind a kernel (compiling nothing); for its ``signatures``."""
    _install()
    return _DISPATCHERS.get(stand_in, stand_in)


def public_kernels() -> dict[str, Any]:
    """Every public kernel defined so far, by qualified name, as its dispatcher."""
    _install()
    return {f"{s.__module__}.{s.__name__}": _DISPATCHERS[s] for s in _PUBLIC}
