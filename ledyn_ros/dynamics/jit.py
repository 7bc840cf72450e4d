"""Machine code for the symbolic kernels, through numba, when it is installed.

A :class:`~ledyn_ros.dynamics.symbolic.Kernel` is straight-line Python source; evaluated by CPython
each of its ~1000 float operations costs ~20 ns (the PUMA split: ~21 µs). numba compiles the same
source to machine code: ~1.3 µs for the split, ~1 µs for the total — the same operations in the
same order, so the results are bit for bit those of the Python kernel (``test/test_jit.py``).

Compiling costs ~1.5 ms of CPU per operation of a kernel, ~0.8 ms with ``float_typing_memo`` (the
Panda's two one-state kernels, 2650 operations: ~2 s), so it is done only where it pays:

- ``LEDYN_JIT=auto`` (default): a kernel is compiled at its ``AUTO_AFTER``-th one-state call (a
  loop), or when a caller asks for it (the node does, when it loads a model);
- ``LEDYN_JIT=always``: at the first one-state call;
- ``LEDYN_JIT=off``: never.

Compiled kernels are cached on disk (``$LEDYN_CACHE_DIR``, default ``~/.cache/ledyn_ros``; numba's
own cache beside the generated source), so a later process loads one in milliseconds. Without numba,
with an unwritable cache (then compiled in memory only) or on any compile error, the Python kernel
stays in use and ``status`` says why.

A batch (N states) goes to a batch kernel in machine code -- the one-state kernel's operations over
a range of states, 64 states at a time: the sines and cosines of a chunk first, then the rest (only
+ - *, which the compiler runs as SIMD code over several states at once), bit for bit the one-state
kernels; compiled without the GIL and run by one thread per core on disjoint ranges, writing
straight into the outputs (scratch: a few tens of kB per thread) -- when ``LEDYN_JIT=always``, or
for ``auto`` when N >= ``AUTO_BATCH`` (a first compile of seconds pays there; it is cached like the
others). Smaller batches, ``off`` and no numba: numpy, chunked (the same operations on arrays; equal
to the one-state kernels to rounding, not to the bit, since numpy's sin and cos are not libm's).

Importing a cached module runs it, and numba's cache index is a pickle, so the cache is trusted
only when it is this user's alone: the folder, its parent and numba's ``__pycache__`` must be owned
by the current user and writable by nobody else, and a cached source must be a file of that user,
not writable by others, holding exactly the source generated now. Otherwise the kernel is compiled
in memory (``status`` says what was refused) and nothing from the folder is imported.
"""
from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import math
import operator
import os
import stat
import sys
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

AUTO_AFTER = 200
AUTO_BATCH = 100_000   # states: a batch this large is worth its first compile (then it is cached)


def threads() -> int:
    """Threads for a compiled batch: ``$LEDYN_THREADS``, else one per core this process may use."""
    try:
        return max(1, int(os.environ["LEDYN_THREADS"]))
    except (KeyError, ValueError):
        return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


def run_split(fn, n_states: int) -> None:
    """``fn(lo, hi)`` over 0..n_states in one contiguous range per thread (``fn`` releases the GIL),
    the last range in the calling thread."""
    k = min(threads(), max(1, n_states // 1024))
    bounds = [n_states * i // k for i in range(k + 1)]
    if k == 1:
        fn(0, n_states)
        return
    with ThreadPoolExecutor(k - 1) as pool:
        futures = [pool.submit(fn, bounds[i], bounds[i + 1]) for i in range(k - 1)]
        fn(bounds[k - 1], bounds[k])
        for f in futures:
            f.result()


def batch_wanted(n_states: int) -> bool:
    """Whether a batch of ``n_states`` goes to the compiled batch kernel."""
    m = mode()
    return m == "always" or (m == "auto" and n_states >= AUTO_BATCH)


def mode() -> str:
    m = os.environ.get("LEDYN_JIT", "auto").strip().lower()
    return m if m in ("auto", "always", "off") else "auto"


def cache_dir() -> Path | None:
    """A writable folder for generated kernel sources (and numba's cache beside them), or None."""
    d, _ = trusted_cache_dir()
    return d


def _untrusted(path: Path, want_dir: bool) -> str | None:
    """Why ``path`` may not be trusted (None: it is this user's alone)."""
    st = os.lstat(path)
    kind = stat.S_ISDIR(st.st_mode) if want_dir else stat.S_ISREG(st.st_mode)
    if not kind:
        return f"{path} is not a {'folder' if want_dir else 'regular file'}"
    if st.st_uid != os.getuid():
        return f"{path} belongs to uid {st.st_uid}, not to this user ({os.getuid()})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"{path} is writable by group or others (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def trusted_cache_dir() -> tuple[Path | None, str]:
    """(the kernel cache folder, "") or (None, why it is not used): it must be writable and, with its
    parent and numba's ``__pycache__`` in it, owned by this user and writable by nobody else."""
    base = os.environ.get("LEDYN_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "ledyn_ros")
    d = Path(base) / "kernels"
    try:
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
        if not os.access(d, os.W_OK):
            return None, "no writable cache folder"
        for path in (d.parent, d, d / "__pycache__"):
            if path.name == "__pycache__" and not os.path.lexists(path):
                continue
            why = _untrusted(path, want_dir=True)
            if why:
                return None, f"cache refused: {why}"
    except OSError as exc:
        return None, f"no writable cache folder ({exc.strerror or exc})"
    return d, ""


HEADER = "from math import sin, cos\n\nimport numpy as np\n\n\n"   # what a kernel's module holds before its source


def kernel_module_name(source: str) -> str:
    """The cached module's name of a kernel source: a hash of numba's and Python's versions and the
    module's text (``HEADER`` and the source)."""
    import numba
    return "ledyn_kernel_" + hashlib.sha256(f"{numba.__version__} {sys.version}\n{HEADER}{source}".encode()).hexdigest()[:20]


def compile_source(name: str, source: str, n_args: int, warm: tuple | None = None):
    """``(function, status)``: the kernel ``name`` (``n_args`` float arguments) defined by
    ``source``, compiled by numba, or ``(None, reason)`` when that cannot be done. ``warm``: the
    arguments of the first call (which compiles, or loads from the cache) for a batch kernel --
    arrays and a range of states, compiled to run without the GIL -- instead of ``n_args`` floats."""
    try:
        import numba
    except ImportError:
        return None, "numba not installed"
    batch = warm is not None
    text = (HEADER + source).encode()
    modname = kernel_module_name(source)
    try:
        d, why = trusted_cache_dir()
        if d is not None:
            path = d / f"{modname}.py"
            if not os.path.lexists(path):              # written whole or not at all (parallel processes)
                fd, tmp = tempfile.mkstemp(dir=d, suffix=".tmp")
                with os.fdopen(fd, "wb") as f:
                    f.write(text)
                os.replace(tmp, path)
            why = _untrusted(path, want_dir=False)
            if why is None and hashlib.sha256(path.read_bytes()).digest() != hashlib.sha256(text).digest():
                why = f"{path} is not the source generated for this kernel"
            if why:
                d, why = None, f"cache refused: {why}"
        if d is not None:
            mod = sys.modules.get(modname)
            if mod is None:                            # registered: numba's cache finds it by name
                spec = importlib.util.spec_from_file_location(modname, path)
                mod = importlib.util.module_from_spec(spec)
                sys.modules[modname] = mod
                spec.loader.exec_module(mod)
            fn, where = numba.njit(cache=True, nogil=batch)(getattr(mod, name)), f"cached in {d}"
        else:
            ns = {"sin": math.sin, "cos": math.cos, "np": np}
            exec(compile(source, f"<ledyn jit {name}>", "exec"), ns)
            fn, where = numba.njit(nogil=batch)(ns[name]), f"not cached ({why})"
        with float_typing_memo():
            fn(*(warm if batch else [0.0] * n_args))   # numba compiles (or loads) on the first call
        return (fn if batch else direct(fn)), f"compiled by numba {numba.__version__}, {where}"
    except Exception as exc:  # noqa: BLE001 - broad on purpose: numba and LLVM (a C layer) fail in many kinds
        # (NumbaError's subclasses, but also internal AssertionError/KeyError/TypeError, OSError of its cache);
        # any of them leaves the Python kernel in use, said in the status
        return None, f"numba could not compile it: {type(exc).__name__}: {exc}"


_MEMO_LOCK = threading.Lock()      # one hook at a time (compiles from two threads)


@contextlib.contextmanager
def float_typing_memo():
    """While a kernel compiles: numba's signature for each of + - * -x sin cos on float64 found once
    and reused. numba types every operation of a kernel anew through all its templates (~0.5 ms
    each), once in type inference and once more in lowering, and a kernel is ~10³ of those few
    operations on float64, so the first answer for (typing context, operation, argument types) is
    the answer for all of them. It is numba's own answer (``types.Function.get_call_type``,
    computed the first time, with its side effects); nothing else is memoised, and the hook is
    removed afterwards. Where numba's internals are not what this expects, compiling goes on
    without it."""
    try:
        from numba.core import types
        original = types.Function.get_call_type
    except (ImportError, AttributeError):
        yield None
        return
    keys = {operator.add, operator.sub, operator.mul, operator.neg, math.sin, math.cos}
    memo: dict = {}
    stats = {"hits": 0, "misses": 0}

    def get_call_type(self, context, args, kws):
        if kws or getattr(self, "typing_key", None) not in keys or not all(a is types.float64 for a in args):
            return original(self, context, args, kws)
        key = (id(context), self, tuple(args))
        sig = memo.get(key)
        if sig is None:
            stats["misses"] += 1
            sig = original(self, context, args, kws)
            if sig is not None:
                memo[key] = sig
        else:
            stats["hits"] += 1
        return sig

    with _MEMO_LOCK:
        types.Function.get_call_type = get_call_type
        try:
            yield stats
        finally:
            types.Function.get_call_type = original


def direct(dispatcher):
    """The machine code of a dispatcher compiled for one signature, called without numba's type
    dispatch (~1 µs for 28 float arguments, as much as the PUMA's total itself): the same compiled
    function, its arguments converted by the signature's types. The dispatcher itself if numba
    offers no such handle."""
    try:
        (sig,) = dispatcher.signatures
        return dispatcher.overloads[sig].entry_point
    except (ValueError, KeyError, AttributeError, TypeError):  # not one signature, or numba internals of
        # another version (no overloads / entry_point): keep its dispatcher
        return dispatcher
