"""A small symbolic tracer that turns a dynamics algorithm into straight-line Python code.

This is the report's idea of a "simplified symbolic" formulation (§3, and Table 1's FORTRAN
program), done by machine: the algorithm is run once on symbols instead of numbers; every product
with a structural zero or one of the arm (DH twists of ±π/2, zero offsets, zero COM components) is
folded away, common subexpressions are shared, and what is left is emitted as a Python function of
scalars. The same source runs on floats (one state) and on numpy arrays (a batch of states,
element-wise), so both paths share one derivation.
"""
from __future__ import annotations

import math
import threading

import numpy as np

from . import jit

BATCH_CHUNK = 64   # states per pass of a compiled batch (see Kernel.batch_source)

_CONST, _INPUT, _ADD, _SUB, _MUL, _NEG, _SIN, _COS = range(8)


class Graph:
    """The expression DAG: nodes are (op, a, b); identical nodes are created once (CSE)."""

    def __init__(self):
        self.nodes: list[tuple] = []
        self._memo: dict[tuple, int] = {}
        self.inputs: list[str] = []

    def _node(self, key: tuple) -> "Sym":
        idx = self._memo.get(key)
        if idx is None:
            idx = len(self.nodes)
            self.nodes.append(key)
            self._memo[key] = idx
        return Sym(self, idx)

    def const(self, value: float) -> "Sym":
        v = float(value)
        return self._node((_CONST, v + 0.0, None))      # + 0.0 turns -0.0 into 0.0

    def input(self, name: str) -> "Sym":
        self.inputs.append(name)
        return self._node((_INPUT, name, None))

    def value(self, x) -> "Sym":
        return x if isinstance(x, Sym) else self.const(x)


class Sym:
    """A scalar expression in a :class:`Graph`, with folding of constants, zeros and ones."""
    __slots__ = ("g", "i")

    def __init__(self, g: Graph, i: int):
        self.g, self.i = g, i

    @property
    def _key(self):
        return self.g.nodes[self.i]

    def const_value(self):
        k = self._key
        return k[1] if k[0] == _CONST else None

    def __add__(self, other):
        a, b = self, self.g.value(other)
        ca, cb = a.const_value(), b.const_value()
        if ca is not None and cb is not None:
            return self.g.const(ca + cb)
        if ca == 0.0:
            return b
        if cb == 0.0:
            return a
        if b._key[0] == _NEG:
            return a - Sym(self.g, b._key[1])
        if a._key[0] == _NEG:
            return b - Sym(self.g, a._key[1])
        return self.g._node((_ADD, min(a.i, b.i), max(a.i, b.i)))

    __radd__ = __add__

    def __sub__(self, other):
        a, b = self, self.g.value(other)
        ca, cb = a.const_value(), b.const_value()
        if ca is not None and cb is not None:
            return self.g.const(ca - cb)
        if cb == 0.0:
            return a
        if ca == 0.0:
            return -b
        if a.i == b.i:
            return self.g.const(0.0)
        if b._key[0] == _NEG:
            return a + Sym(self.g, b._key[1])
        return self.g._node((_SUB, a.i, b.i))

    def __rsub__(self, other):
        return self.g.value(other) - self

    def __mul__(self, other):
        a, b = self, self.g.value(other)
        ca, cb = a.const_value(), b.const_value()
        if ca is not None and cb is not None:
            return self.g.const(ca * cb)
        if ca == 0.0 or cb == 0.0:
            return self.g.const(0.0)
        if ca == 1.0:
            return b
        if cb == 1.0:
            return a
        if ca == -1.0:
            return -b
        if cb == -1.0:
            return -a
        neg = False
        if a._key[0] == _NEG:
            a, neg = Sym(self.g, a._key[1]), not neg
        if b._key[0] == _NEG:
            b, neg = Sym(self.g, b._key[1]), not neg
        if ca is not None and ca < 0:
            a, neg = self.g.const(-ca), not neg
        if cb is not None and cb < 0:
            b, neg = self.g.const(-cb), not neg
        prod = self.g._node((_MUL, min(a.i, b.i), max(a.i, b.i)))
        return -prod if neg else prod

    __rmul__ = __mul__

    def __neg__(self):
        c = self.const_value()
        if c is not None:
            return self.g.const(-c)
        if self._key[0] == _NEG:
            return Sym(self.g, self._key[1])
        return self.g._node((_NEG, self.i, None))


def sin(x):
    if isinstance(x, Sym):
        c = x.const_value()
        return x.g.const(math.sin(c)) if c is not None else x.g._node((_SIN, x.i, None))
    return math.sin(x)


def cos(x):
    if isinstance(x, Sym):
        c = x.const_value()
        return x.g.const(math.cos(c)) if c is not None else x.g._node((_COS, x.i, None))
    return math.cos(x)


class Kernel:
    """Straight-line code for ``outputs`` of ``graph``, callable on floats or on numpy arrays.

    ``scalar(*inputs)`` and ``array(*inputs)`` return a tuple with one entry per output -- or, with
    ``groups=k``, a tuple of k tuples of consecutive outputs (the split's four parts, built by the
    compiled code rather than sliced by the caller); an output that folded to a constant comes back
    as a float in both. ``one(*inputs)`` is ``scalar`` for
    callers evaluating one state at a time: it switches itself to machine code (``jit.py``) when
    numba is there and the kernel is called often enough, or when ``compiled()`` is asked for.
    """

    def __init__(self, graph: Graph, outputs, name: str = "kernel", groups: int = 1):
        self.name = name
        self.input_names = list(graph.inputs)
        self.groups = groups
        self._graph, self._outputs = graph, [graph.value(o) for o in outputs]
        self._lines, self._results, self.n_ops = _emit(graph, self._outputs)
        size = len(self._results) // groups
        ret = ", ".join(self._results) if groups == 1 else ", ".join(
            "(" + ", ".join(self._results[g * size:(g + 1) * size]) + ",)" for g in range(groups))
        self.source = (f"def {name}({', '.join(self.input_names)}):\n" + "\n".join(self._lines)
                       + f"\n    return ({ret},)\n")
        self.batch_jit_status = "not compiled"
        self._batch = None
        code = compile(self.source, f"<ledyn symbolic {name}>", "exec")
        ns_scalar = {"sin": math.sin, "cos": math.cos}
        ns_array = {"sin": np.sin, "cos": np.cos}
        exec(code, ns_scalar)
        exec(code, ns_array)
        self.scalar = ns_scalar[name]
        self.array = ns_array[name]
        self.jit_status = "not compiled"
        self._compiled = None
        self._calls = 0
        self._lock = threading.Lock()
        m = jit.mode()
        self.one = self.scalar if m == "off" else self._counting
        self._auto_after = 1 if m == "always" else jit.AUTO_AFTER

    def _counting(self, *args):
        self._calls += 1
        if self._calls >= self._auto_after:
            self.one = self.compiled()
        return self.scalar(*args)

    @property
    def is_compiled(self) -> bool:
        """Whether machine code is at hand (and so ``one`` is it)."""
        return self._compiled is not None and self._compiled is not self.scalar

    def compiled(self):
        """The machine-code kernel (compiled now if need be), or ``scalar`` if it cannot be had
        (``jit_status`` says why). Also makes ``one`` that function."""
        with self._lock:
            if self._compiled is None:
                fn, self.jit_status = jit.compile_source(self.name, self.source, len(self.input_names))
                self._compiled = fn if fn is not None else self.scalar
            self.one = self._compiled
            return self._compiled

    def batch_compiled(self, arrays: int, width: int):
        """The machine-code batch of :meth:`batch_source` (compiled now if need be, cached like the
        one-state kernel), or None if it cannot be had (``batch_jit_status`` says why)."""
        with self._lock:
            if self._batch is None:
                size = len(self._results) // self.groups
                warm = (*(np.zeros((1, width)) for _ in range(arrays)),
                        np.zeros(len(self.input_names) - arrays * width), np.zeros((self.groups, 1, size)), 0, 1)
                fn, self.batch_jit_status = jit.compile_source(f"batch_{self.name}",
                                                               self.batch_source(arrays, width), 0, warm=warm)
                self._batch = fn if fn is not None else False
            return self._batch or None

    def batch_scratch_bytes(self, arrays: int, width: int) -> int:
        """The scratch memory of :meth:`batch_source`'s code per thread: its three tables of one
        chunk (numba allocates them outside Python's allocator, where tracemalloc cannot see)."""
        rows = arrays * width + len(_trig_nodes(self._graph, self._outputs)) + len(self._results)
        return rows * BATCH_CHUNK * 8

    def batch_source(self, arrays: int, width: int) -> str:
        """Source of ``batch_<name>(a0, ..., c, out, lo, hi)``: this kernel's operations for the
        states lo <= s < hi of a batch, input k·width + j read from a_k[s, j] (``arrays`` arrays
        of shape (N, width)), the inputs after those from the vector c, output g·size + j written
        to out[g, s, j] (out of shape (groups, N, size)). Compiled without the GIL, so threads run
        it on disjoint ranges of states on every core.

        It works through ``BATCH_CHUNK`` states at a time in three loops over the chunk: (1) the
        inputs copied into the columns of a small table, and every sin and cos of the kernel
        evaluated (libm calls, which keep a loop scalar); (2) the rest of the kernel -- nothing
        but + - * on the table's columns, one state per iteration, which the compiler turns into
        SIMD code over several states at once; (3) the outputs copied from their columns into
        ``out``. Each value is the same IEEE operation on the same operands as in the one-state
        kernel, so the results are bit for bit its own. Scratch: the three tables of one chunk
        per thread (a few tens of kB), whatever N is."""
        n_state = arrays * width
        size = len(self._results) // self.groups
        n_out = len(self._results)
        arr = [f"a{k}" for k in range(arrays)]
        trig = _trig_nodes(self._graph, self._outputs)
        t_lines, t_results, _ = _emit(self._graph, [Sym(self._graph, i) for i in trig])
        b_lines, b_results, _ = _emit(self._graph, self._outputs,
                                      leaves={i: f"t{k}" for k, i in enumerate(trig)})
        state = self.input_names[:n_state]
        lines = [f"def batch_{self.name}({', '.join(arr)}, c, out, lo, hi):"]
        lines += [f"    {nm} = c[{i}]" for i, nm in enumerate(self.input_names[n_state:])]
        lines += [f"    in_ = np.empty(({max(1, n_state)}, {BATCH_CHUNK}))",
                  f"    trig_ = np.empty(({max(1, len(trig))}, {BATCH_CHUNK}))",
                  f"    out_ = np.empty(({max(1, n_out)}, {BATCH_CHUNK}))",
                  f"    for s0_ in range(lo, hi, {BATCH_CHUNK}):",
                  f"        cnt_ = min({BATCH_CHUNK}, hi - s0_)",
                  "        for s in range(cnt_):"]
        lines += [f"            {nm} = {arr[i // width]}[s0_ + s, {i % width}]" for i, nm in enumerate(state)]
        lines += [f"            in_[{i}, s] = {nm}" for i, nm in enumerate(state)]
        lines += ["        " + line for line in t_lines]
        lines += [f"            trig_[{k}, s] = {expr}" for k, expr in enumerate(t_results)]
        lines.append("        for s in range(cnt_):")
        lines += [f"            {nm} = in_[{i}, s]" for i, nm in enumerate(state)]
        lines += [f"            t{k} = trig_[{k}, s]" for k in range(len(trig))]
        lines += ["        " + line for line in b_lines]
        lines += [f"            out_[{k}, s] = {expr}" for k, expr in enumerate(b_results)]
        lines.append("        for s in range(cnt_):")
        lines += [f"            out[{k // size}, s0_ + s, {k % size}] = out_[{k}, s]" for k in range(n_out)]
        return "\n".join(lines) + "\n"


def _args_of(nodes, i):
    op, a, b = nodes[i]
    if op in (_ADD, _SUB, _MUL):
        return (a, b)
    if op in (_NEG, _SIN, _COS):
        return (a,)
    return ()


def _trig_nodes(graph: Graph, outputs) -> list:
    """The sin and cos nodes ``outputs`` depend on, in graph order."""
    nodes, seen, stack = graph.nodes, set(), [o.i for o in outputs]
    while stack:
        i = stack.pop()
        if i not in seen:
            seen.add(i)
            stack += _args_of(nodes, i)
    return sorted(i for i in seen if nodes[i][0] in (_SIN, _COS))


def _emit(graph: Graph, outputs, max_depth: int = 12, leaves: dict | None = None):
    """The body's lines (4 spaces in), each output's expression, the operation count: dead nodes
    dropped, single-use nodes inlined into their user (fewer loads and stores per operation),
    registers reused once a value is dead. ``leaves``: nodes taken as given, by the name of the
    variable holding them (what they depend on is not emitted for them)."""
    nodes = graph.nodes
    leaves = leaves or {}

    def args_of(i):
        return () if i in leaves else _args_of(nodes, i)

    needed = set()
    stack = [o.i for o in outputs]
    while stack:
        i = stack.pop()
        if i not in needed:
            needed.add(i)
            stack += args_of(i)
    order = sorted(needed)
    users: dict[int, list[int]] = {i: [] for i in order}
    for i in order:
        for a in args_of(i):
            users[a].append(i)
    pinned = {o.i for o in outputs}
    leaf = {i for i in order if nodes[i][0] in (_CONST, _INPUT) or i in leaves}

    # inline a node into its only user, unless it is an output, a leaf, or would nest too deep
    depth: dict[int, int] = {}
    inline: set[int] = set()
    for i in order:
        if i in leaf:
            depth[i] = 0
            continue
        d = 1 + max((depth[a] for a in args_of(i) if a in inline), default=0)
        depth[i] = d
        if i not in pinned and len(users[i]) == 1 and d < max_depth:
            inline.add(i)
    # where each value is really evaluated: an inlined node at its user's line
    line_of: dict[int, int] = {}
    for i in reversed(order):
        line_of[i] = line_of[users[i][0]] if i in inline else i
    free_at: dict[int, list[int]] = {}
    for i in order:
        if i in leaf or i in inline or i in pinned:
            continue
        last = max(line_of[u] for u in users[i])
        free_at.setdefault(last, []).append(i)

    text: dict[int, str] = {}
    free: list[str] = []
    n_regs = 0
    lines = []
    n_ops = 0
    for i in order:
        op, a, b = nodes[i]
        if i in leaves:
            text[i] = leaves[i]
            continue
        if op == _CONST:
            text[i] = repr(a) if a >= 0 else f"({a!r})"
            continue
        if op == _INPUT:
            text[i] = a
            continue
        n_ops += 1
        if op == _ADD:
            expr = f"{text[a]} + {text[b]}"
        elif op == _SUB:
            expr = f"{text[a]} - {text[b]}"
        elif op == _MUL:
            expr = f"{text[a]} * {text[b]}"
        elif op == _NEG:
            expr = f"-{text[a]}"
        elif op == _SIN:
            expr = f"sin({text[a]})"
        else:
            expr = f"cos({text[a]})"
        if i in inline:
            text[i] = f"({expr})"
            continue
        for dead in free_at.get(i, ()):
            free.append(text[dead])
        reg = free.pop() if free else f"r{n_regs}"
        if reg == f"r{n_regs}":
            n_regs += 1
        lines.append(f"    {reg} = {expr}")
        text[i] = reg
    return lines, [text[o.i] for o in outputs], n_ops
