"""Machine code for the symbolic kernels, through numba, when it is installed.

A :class:`~ledyn_ros.dynamics.symbolic.Kernel` is straight-line Python source; evaluated by CPython
each of its ~1000 float operations costs ~20 ns (the PUMA split: ~21 µs). numba compiles the same
source to machine code: ~1.3 µs for the split, ~1 µs for the total — the same operations in the
same order, so the results are bit for bit those of the Python kernel (``test/test_jit.py``).

Compiling costs ~1 s per kernel, so it is done only where it pays:

- ``LEDYN_JIT=auto`` (default): a kernel is compiled at its ``AUTO_AFTER``-th one-state call (a
  loop), or when a caller asks for it (the node does, when it loads a model);
- ``LEDYN_JIT=always``: at the first one-state call;
- ``LEDYN_JIT=off``: never.

Compiled kernels are cached on disk (``$LEDYN_CACHE_DIR``, default ``~/.cache/ledyn_ros``; numba's
own cache beside the generated source), so a later process loads one in milliseconds. Without numba,
with an unwritable cache (then compiled in memory only) or on any compile error, the Python kernel
stays in use and ``status`` says why. The batch path stays numpy (already vectorised).
"""
from __future__ import annotations

import hashlib
import importlib.util
import math
import os
import sys
import tempfile
from pathlib import Path

AUTO_AFTER = 200


def mode() -> str:
    m = os.environ.get("LEDYN_JIT", "auto").strip().lower()
    return m if m in ("auto", "always", "off") else "auto"


def cache_dir() -> Path | None:
    """A writable folder for generated kernel sources (and numba's cache beside them), or None."""
    base = os.environ.get("LEDYN_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "ledyn_ros")
    d = Path(base) / "kernels"
    try:
        d.mkdir(parents=True, exist_ok=True)
        if not os.access(d, os.W_OK):
            return None
    except OSError:
        return None
    return d


def compile_source(name: str, source: str, n_args: int):
    """``(function, status)``: the kernel ``name`` (``n_args`` float arguments) defined by
    ``source``, compiled by numba, or ``(None, reason)`` when that cannot be done."""
    try:
        import numba
    except ImportError:
        return None, "numba not installed"
    header = "from math import sin, cos\n\n\n"
    digest = hashlib.sha256(f"{numba.__version__} {sys.version}\n{source}".encode()).hexdigest()[:20]
    modname = f"ledyn_kernel_{digest}"
    try:
        d = cache_dir()
        if d is not None:
            path = d / f"{modname}.py"
            if not path.exists():                      # written whole or not at all (parallel processes)
                fd, tmp = tempfile.mkstemp(dir=d, suffix=".tmp")
                with os.fdopen(fd, "w") as f:
                    f.write(header + source)
                os.replace(tmp, path)
            mod = sys.modules.get(modname)
            if mod is None:                            # registered: numba's cache finds it by name
                spec = importlib.util.spec_from_file_location(modname, path)
                mod = importlib.util.module_from_spec(spec)
                sys.modules[modname] = mod
                spec.loader.exec_module(mod)
            fn, where = numba.njit(cache=True)(getattr(mod, name)), f"cached in {d}"
        else:
            ns = {"sin": math.sin, "cos": math.cos}
            exec(compile(source, f"<ledyn jit {name}>", "exec"), ns)
            fn, where = numba.njit(ns[name]), "not cached (no writable cache folder)"
        fn(*([0.0] * n_args))                          # numba compiles (or loads) on the first call
        return direct(fn), f"compiled by numba {numba.__version__}, {where}"
    except Exception as exc:  # noqa: BLE001 - any failure leaves the Python kernel in use
        return None, f"numba could not compile it: {type(exc).__name__}: {exc}"


def direct(dispatcher):
    """The machine code of a dispatcher compiled for one signature, called without numba's type
    dispatch (~1 µs for 28 float arguments, as much as the PUMA's total itself): the same compiled
    function, its arguments converted by the signature's types. The dispatcher itself if numba
    offers no such handle."""
    try:
        (sig,) = dispatcher.signatures
        return dispatcher.overloads[sig].entry_point
    except Exception:  # noqa: BLE001 - numba internals of another version: keep its dispatcher
        return dispatcher
