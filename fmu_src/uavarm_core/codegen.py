"""Trace scalar code into straight-line kernels, emitted as Python and as C.

How to use it (the API other modules build on)::

    from uavarm.core import codegen, scalar

    def law(x, k):                      # plain code on scalars: +, -, *, /, the functions of
        n = scalar.sqrt(x[0] * x[0] + x[1] * x[1])          # uavarm_core.scalar, comparisons
        return [x[0] / scalar.select(n > k[0], n, 1.0), n]  # and scalar.select, no ``if``

    tr = codegen.Tracer()
    x = tr.inputs("x", 2)               # run-time inputs: a list of traced scalars
    k = tr.constants("k", [1e-9])       # run-time constants (parameters): symbols for the
                                        # nonzero values, a folded 0.0 for the zero ones
    src = tr.kernel("law", [("x", x)], law(x, k), constants=[("k", k)])
    lib = codegen.KernelLibrary([src], tag="example")   # C if a compiler is found, else Python
    f = lib.bind("law", k=[1e-9])       # constants are bound once; f(x) -> list of floats
    f([3.0, 4.0])                       # [0.6, 5.0]

* :class:`Tracer` records the operations on its :class:`Sym` values (a subclass of
  :class:`uavarm_core.scalar.Traced`, so every function of :mod:`.scalar` traces).
  :meth:`Tracer.inputs` declares a run-time input vector, :meth:`Tracer.constants` a constant
  vector whose zeros are folded (the kernel records which slots it folded: binding a nonzero
  value there raises :class:`StructureError`, and the caller traces again for the new
  structure). :meth:`Tracer.kernel` gives a :class:`KernelSource` with the Python and the C
  text; ``ret`` chooses what the kernel returns: ``"list"`` of floats, ``"scalar"``, or
  ``"pack"`` (the outputs as native-order packed doubles, for a numpy array without a per-element
  conversion).
* :class:`KernelLibrary` holds kernel sources; :meth:`KernelLibrary.bind` returns a callable
  with the constants bound. The C backend puts all kernels of a library in one shared object
  (``cc -O2 -fPIC -shared -ffp-contract=off``, never fast-math), cached under
  :func:`cache_dir` by the hash of its source, and calls them through ctypes with the argument
  buffers allocated once per bound kernel. Without a compiler, or with the environment variable
  ``UAVARM_KERNELS=python``, the generated Python runs instead (``UAVARM_KERNELS=c`` makes a
  failing compiler an error). :func:`write_bundle` / :func:`load_bundle` save a library with its
  compiled object in a folder (the FMU build ships them so that instantiation neither traces
  nor compiles).
* :class:`CFunction` is C that another module generates (not traced; e.g. a random generator's
  loops), listed among a library's sources: it is compiled into the same shared object and
  shipped in the same bundle, and :meth:`KernelLibrary.c_function` gives its ``ctypes`` function
  (None on the Python backend, where the caller runs its own Python of it).

What it promises. Only rewrites that are exact in IEEE round-to-nearest arithmetic are applied
(for finite values): ``x*0 = 0``, ``x*1 = x``, ``x+0 = x``, ``x/1 = x``, ``a + (-b) = a - b``,
``(-a)*b = -(a*b)``, ``-(a-b) = b-a``, the commutativity of ``+`` and ``*`` and the sharing of
common subexpressions. So a kernel performs the float operations of the traced code on floats,
in the same order, minus those whose result is known: bit for bit the plain-float run (up to
the sign of a zero). The C is the same expression graph, one operation per statement, compiled
without contraction of multiply-adds, and ``<math.h>`` functions where :mod:`math` calls the
same C library: the C kernel equals the Python kernel bit for bit (``tests/test_codegen.py``).
"""
from __future__ import annotations

import ctypes
import json
import linecache
import math
import os
import re
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path

from . import scalar

__all__ = [
    "C_FLAGS", "CFunction", "CodegenError", "FoldedSlot", "KernelLibrary", "KernelSource", "LibraryCache",
    "StructureError", "Sym", "Tracer",
    "backend_choice", "c_array", "c_double", "c_string", "cache_dir", "find_compiler", "folded_table", "load_bundle",
    "shipped_bundle", "write_bundle",
]

# Inlined single-use subexpressions nest at most this deep in the Python text before being
# given a local name (CPython's parser refuses more than 200 nested parentheses).
_MAX_INLINE_DEPTH = 24
_TOKEN = re.compile("\x00([0-9]+)\x01")
# -ffp-contract=off: without it the compiler fuses a*b + c into one rounding and the bits change.
C_FLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math")
# Bumped when the emitted text or the calling convention changes (part of the cache key).
FORMAT = 1

_UNARY = ("sqrt", "sin", "cos", "tan", "asin", "exp", "expm1", "fabs")
_BINARY = ("atan2", "remainder")
_COMPARE = ("<", "<=", ">", ">=")
_MATH = {name: getattr(math, name) for name in _UNARY + _BINARY}


class CodegenError(RuntimeError):
    """A kernel could not be traced, emitted, compiled or loaded; the message says which."""


class StructureError(ValueError):
    """Constants bound to a kernel have a nonzero value in a slot the kernel folded to zero
    (or the wrong length): the kernel was traced for another structure; trace again."""


# ---------------------------------------------------------------------------------------------
# Traced scalars.
# ---------------------------------------------------------------------------------------------

def _is_num(x) -> bool:
    return not isinstance(x, Sym)


class Sym(scalar.Traced):
    """A scalar unknown until run time; operations on it record nodes in its :class:`Tracer`.

    ``op`` is ``"in"`` (an input or constant slot, ``name`` its local name), an arithmetic
    operator, a function of :mod:`uavarm_core.scalar`, a comparison (a condition) or
    ``"select"``; ``args`` are its operands (:class:`Sym` or float).
    """

    __slots__ = ("tr", "uid", "op", "args", "name")

    def __init__(self, tr, uid, op, args=(), name=None):
        self.tr, self.uid, self.op, self.args, self.name = tr, uid, op, args, name

    # the first and second operands, as the folding rules read them
    @property
    def a(self):
        return self.args[0]

    @property
    def b(self):
        return self.args[1]

    @property
    def is_condition(self) -> bool:
        return self.op in _COMPARE

    def __add__(self, o):
        return self.tr.add(self, o)

    def __radd__(self, o):
        return self.tr.add(o, self)

    def __sub__(self, o):
        return self.tr.sub(self, o)

    def __rsub__(self, o):
        return self.tr.sub(o, self)

    def __mul__(self, o):
        return self.tr.mul(self, o)

    def __rmul__(self, o):
        return self.tr.mul(o, self)

    def __truediv__(self, o):
        return self.tr.div(self, o)

    def __rtruediv__(self, o):
        return self.tr.div(o, self)

    def __neg__(self):
        return self.tr.neg(self)

    def __pos__(self):
        return self

    def __lt__(self, o):
        return self.tr.compare("<", self, o)

    def __le__(self, o):
        return self.tr.compare("<=", self, o)

    def __gt__(self, o):
        return self.tr.compare(">", self, o)

    def __ge__(self, o):
        return self.tr.compare(">=", self, o)

    def call(self, fn: str, *args, _binary: bool = False):
        if _binary:
            return self.tr.call(fn, *args)
        return self.tr.call(fn, self)

    def select(self, a, b):
        return self.tr.select(self, a, b)

    def __bool__(self):
        raise TypeError("a traced value has no truth value: write the choice as "
                        "scalar.select(cond, a, b), the code must not branch on data")

    def __float__(self):
        raise TypeError("a traced value has no float value before run time")

    def __repr__(self):
        return f"Sym({self.op}, uid={self.uid})"


class Tracer:
    """Records the operations on :class:`Sym` values and emits them as kernels."""

    def __init__(self):
        self.nodes: list[Sym] = []
        self.memo: dict = {}
        self._slots: dict[str, tuple[str, int, tuple]] = {}  # arg -> (kind, size, folded)

    # -- declarations
    def inputs(self, name: str, size: int) -> list:
        """``size`` traced scalars, the run-time input vector ``name`` (locals ``name0``...)."""
        self._declare(name, "input", size, ())
        return [self._leaf(f"{name}{k}") for k in range(size)]

    def constants(self, name: str, values, fold: bool = True) -> list:
        """The constant vector ``name``: a traced scalar for each nonzero value, ``0.0`` (folded
        away) for each zero. The folded slots are recorded: the kernel then serves any values
        with zeros there (:meth:`KernelLibrary.bind` checks). With ``fold=False`` every slot is
        a traced scalar (a kernel that serves any values, at the cost of the products with
        zeros; the native FMUs' note measures it)."""
        values = [float(v) for v in values]
        for v in values:
            if not math.isfinite(v):
                raise CodegenError(f"constant vector {name!r} holds a non-finite value {v!r}")
        if not fold:
            self._declare(name, "constant", len(values), ())
            return [self._leaf(f"{name}{k}") for k in range(len(values))]
        folded = tuple(k for k, v in enumerate(values) if v == 0.0)
        self._declare(name, "constant", len(values), folded)
        return [0.0 if v == 0.0 else self._leaf(f"{name}{k}") for k, v in enumerate(values)]

    def _declare(self, name, kind, size, folded):
        # Locals are the name plus a slot number, temporaries t<number>: keep them apart.
        if not name.isidentifier() or name[0] == "_" or name[-1].isdigit() or name in ("t", "out"):
            raise CodegenError(f"argument name {name!r}: an identifier that does not start with "
                               f"'_', does not end in a digit and is not 't' or 'out'")
        if name in self._slots:
            raise CodegenError(f"argument {name!r} declared twice")
        self._slots[name] = (kind, size, folded)

    def dependencies(self, values) -> list:
        """For each of ``values`` (traced scalars or numbers), the input and constant slots its
        expression reaches, as sorted ``(argument, index)`` pairs (empty for a number): which
        parameters a setup kernel's output depends on."""
        memo: dict[int, frozenset] = {}

        def reach(s):
            # Iterative post-order: the graphs are deep (a chain of sums).
            stack = [s]
            while stack:
                x = stack[-1]
                if x.uid in memo:
                    stack.pop()
                    continue
                todo = [a for a in x.args if isinstance(a, Sym) and a.uid not in memo]
                if todo:
                    stack.extend(todo)
                    continue
                stack.pop()
                if x.op == "in":
                    memo[x.uid] = frozenset([_split_slot(x.name)])
                else:
                    memo[x.uid] = frozenset().union(*(memo[a.uid] for a in x.args if isinstance(a, Sym)))
            return memo[s.uid]

        return [tuple(sorted(reach(v))) if isinstance(v, Sym) else () for v in values]

    def _leaf(self, name):
        s = Sym(self, len(self.nodes), "in", (), name)
        self.nodes.append(s)
        return s

    # -- node creation with common-subexpression sharing
    @staticmethod
    def _key(x):
        if isinstance(x, Sym):
            return ("s", x.uid)
        return ("c", float(x).hex())

    def _node(self, op, args, commutative=False):
        keys = tuple(self._key(a) for a in args)
        if commutative and keys[1] < keys[0]:
            args, keys = (args[1], args[0]), (keys[1], keys[0])
        key = (op, keys)
        hit = self.memo.get(key)
        if hit is None:
            hit = Sym(self, len(self.nodes), op,
                      tuple(a if isinstance(a, Sym) else float(a) for a in args))
            self.nodes.append(hit)
            self.memo[key] = hit
        return hit

    @staticmethod
    def _check_operand(x):
        if isinstance(x, Sym):
            if x.is_condition:
                raise CodegenError("a condition is not a number: use it in scalar.select")
            return
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            try:
                float(x)
            except (TypeError, ValueError):
                raise CodegenError(f"cannot trace an operation on {type(x).__name__}") from None

    # -- arithmetic with exact folding
    def neg(self, a):
        if _is_num(a):
            return -a
        if a.op == "neg":
            return a.a
        if a.op == "-":
            return self.sub(a.b, a.a)
        return self._node("neg", (a,))

    def add(self, a, b):
        self._check_operand(a), self._check_operand(b)
        if _is_num(a) and _is_num(b):
            return a + b
        if _is_num(a) and a == 0.0:
            return b
        if _is_num(b) and b == 0.0:
            return a
        if not _is_num(b) and b.op == "neg":
            return self.sub(a, b.a)
        if not _is_num(a) and a.op == "neg":
            return self.sub(b, a.a)
        return self._node("+", (a, b), commutative=True)

    def sub(self, a, b):
        self._check_operand(a), self._check_operand(b)
        if _is_num(a) and _is_num(b):
            return a - b
        if _is_num(b) and b == 0.0:
            return a
        if _is_num(a) and a == 0.0:
            return self.neg(b)
        if not _is_num(b) and b.op == "neg":
            return self.add(a, b.a)
        if not _is_num(a) and a.op == "neg":
            return self.neg(self.add(a.a, b))
        return self._node("-", (a, b))

    def mul(self, a, b):
        self._check_operand(a), self._check_operand(b)
        if _is_num(a) and _is_num(b):
            return a * b
        if _is_num(b):
            a, b = b, a
        if _is_num(a):
            if a == 0.0:
                return 0.0
            if a == 1.0:
                return b
            if a == -1.0:
                return self.neg(b)
            if b.op == "neg":
                return self.mul(-a, b.a)
            return self._node("*", (a, b), commutative=True)
        if a.op == "neg" and b.op == "neg":
            return self.mul(a.a, b.a)
        if a.op == "neg":
            return self.neg(self.mul(a.a, b))
        if b.op == "neg":
            return self.neg(self.mul(a, b.a))
        return self._node("*", (a, b), commutative=True)

    def div(self, a, b):
        self._check_operand(a), self._check_operand(b)
        if _is_num(a) and _is_num(b):
            return a / b
        if _is_num(b) and b == 1.0:
            return a
        if _is_num(a) and a == 0.0:
            return 0.0
        if not _is_num(a) and a.op == "neg":
            return self.neg(self.div(a.a, b))
        if not _is_num(b) and b.op == "neg":
            return self.neg(self.div(a, b.a))
        return self._node("/", (a, b))

    def call(self, fn: str, *args):
        """A function of :mod:`uavarm_core.scalar` (folded when every argument is a number)."""
        want = 1 if fn in _UNARY else 2 if fn in _BINARY else None
        if want is None:
            raise CodegenError(f"unknown scalar function {fn!r}; known: {', '.join(_UNARY + _BINARY)}")
        if len(args) != want:
            raise CodegenError(f"{fn} takes {want} argument(s), got {len(args)}")
        for a in args:
            self._check_operand(a)
        if all(_is_num(a) for a in args):
            return _MATH[fn](*args)
        return self._node(fn, args)

    def compare(self, op: str, a, b):
        """``a op b`` as a traced condition (a bool when both are numbers)."""
        self._check_operand(a), self._check_operand(b)
        if _is_num(a) and _is_num(b):
            return {"<": a < b, "<=": a <= b, ">": a > b, ">=": a >= b}[op]
        return self._node(op, (a, b))

    def select(self, cond, a, b):
        """``a`` where ``cond`` holds, else ``b`` (both computed)."""
        self._check_operand(a), self._check_operand(b)
        if not isinstance(cond, Sym):
            return a if cond else b
        if not cond.is_condition:
            raise CodegenError("scalar.select needs a comparison of traced values as condition")
        if self._key(a) == self._key(b):
            return a
        return self._node("select", (cond, a, b))

    # -- emission
    def kernel(self, name: str, inputs, outputs, constants=(), ret: str = "list") -> "KernelSource":
        """The kernel ``name(inputs...) -> outputs`` with ``constants`` bound at run time.

        Parameters
        ----------
        name : str
            A C and Python identifier, unique within a :class:`KernelLibrary`.
        inputs, constants : sequence of (str, list)
            Argument names declared with :meth:`inputs` / :meth:`constants` and their symbols,
            in call order.
        outputs : sequence of traced scalars or floats
        ret : {"list", "scalar", "pack"}

        Returns
        -------
        KernelSource
        """
        if not name.isidentifier() or name.startswith("_"):
            raise CodegenError(f"kernel name {name!r} must be an identifier not starting with '_'")
        if ret not in ("list", "scalar", "pack"):
            raise CodegenError(f"ret must be 'list', 'scalar' or 'pack', not {ret!r}")
        outputs = list(outputs)
        if ret == "scalar" and len(outputs) != 1:
            raise CodegenError(f"kernel {name}: ret='scalar' needs one output, got {len(outputs)}")
        for o in outputs:
            self._check_operand(o)
        sig_in, sig_c = [], []
        for arglist, kind, sig in ((inputs, "input", sig_in), (constants, "constant", sig_c)):
            for aname, syms in arglist:
                decl = self._slots.get(aname)
                if decl is None or decl[0] != kind:
                    raise CodegenError(f"kernel {name}: {aname!r} was not declared as {kind} "
                                       f"of this tracer")
                sig.append((aname, decl[1]))
        folded = {a: list(self._slots[a][2]) for a, _ in constants}
        live = self._live(outputs)
        py = self._emit_python(name, sig_in, sig_c, outputs, ret, live)
        c = self._emit_c(name, sig_in, sig_c, outputs, live)
        return KernelSource(name=name, inputs=tuple(sig_in), constants=tuple(sig_c),
                            n_out=len(outputs), ret=ret, python=py, c=c, folded=folded)

    def _live(self, outputs):
        """uid -> number of uses, for the nodes the outputs depend on."""
        uses: dict[int, int] = {}
        stack = [o for o in outputs if isinstance(o, Sym)]
        for o in stack:
            uses[o.uid] = uses.get(o.uid, 0) + 1
        seen = set()
        while stack:
            s = stack.pop()
            if s.uid in seen:
                continue
            seen.add(s.uid)
            for c in s.args:
                if isinstance(c, Sym):
                    uses[c.uid] = uses.get(c.uid, 0) + 1
                    stack.append(c)
        return uses

    def _ordered(self, live):
        return [self.nodes[u] for u in sorted(live)]

    def _emit_python(self, name, sig_in, sig_c, outputs, ret, live) -> str:
        ref: dict[int, tuple[str, int]] = {}  # uid -> (expression or local name, nesting depth)

        def operand(x):
            if isinstance(x, Sym):
                return ref[x.uid]
            return _py_literal(x), 0

        indent = "    " * (2 if sig_c else 1)
        lines = []
        if sig_c:
            lines.append(f"def _make_{name}({', '.join(a for a, _ in sig_c)}):")
            for aname, size in sig_c:
                lines.append(f"    {_unpack_names(aname, size)} = {aname}")
        lines.append(f"{indent[4:]}def {name}({', '.join(a for a, _ in sig_in)}):")
        for aname, size in sig_in:
            lines.append(f"{indent}{_unpack_names(aname, size)} = {aname}")
        # First pass: statements whose named operands are tokens; names are given after, so that
        # a local is reused once its value is dead (fewer than 256 locals avoid EXTENDED_ARG on
        # every access and keep the frame small: the large kernels run about twice as fast).
        stmts: list[tuple[int | None, str, list[int]]] = []  # (target uid, expression, used uids)
        used: dict[int, list[int]] = {}  # uid -> named uids inside its (inlined) expression

        def token(uid):
            return f"\x00{uid}\x01"

        for s in self._ordered(live):
            if s.op == "in":
                ref[s.uid] = (s.name, 0)
                used[s.uid] = []
                continue
            ops = [operand(x) for x in s.args]
            depth = max(d for _, d in ops) + 1
            e = [x for x, _ in ops]
            if s.op == "neg":
                expr = f"(-{e[0]})"
            elif s.op in _MATH:
                expr = f"_{s.op}({', '.join(e)})"
            elif s.op == "select":
                expr = f"({e[1]} if {e[0]} else {e[2]})"
            else:
                expr = f"({e[0]} {s.op} {e[1]})"
            inner = [u for x in s.args if isinstance(x, Sym) for u in used[x.uid]]
            if live.get(s.uid, 0) > 1 or depth > _MAX_INLINE_DEPTH:
                stmts.append((s.uid, expr, inner))
                ref[s.uid] = (token(s.uid), 0)
                used[s.uid] = [s.uid]
            else:
                ref[s.uid] = (expr, depth)
                used[s.uid] = inner
        outs = [operand(o)[0] for o in outputs]
        stmts.append((None, ", ".join(outs), [u for o in outputs if isinstance(o, Sym) for u in used[o.uid]]))
        last = {}
        for i, (_, _, uses) in enumerate(stmts):
            for u in uses:
                last[u] = i
        names: dict[int, str] = {}
        free: list[str] = []
        n_names = 0
        body = []
        for i, (target, expr, uses) in enumerate(stmts):
            text = _TOKEN.sub(lambda m: names[int(m.group(1))], expr)
            for u in dict.fromkeys(uses):  # dead after this statement: the name is free again
                if last[u] == i:
                    free.append(names[u])
            if target is None:
                body.append(text)
                break
            if free:
                names[target] = free.pop()
            else:
                names[target] = f"t{n_names}"
                n_names += 1
            lines.append(f"{indent}{names[target]} = {text}")
        outs_text = body[0]
        if ret == "scalar":
            lines.append(f"{indent}return {outs_text}")
        elif ret == "pack":
            lines.append(f"{indent}return _pack{len(outs)}({outs_text})")
        else:
            lines.append(f"{indent}return [{outs_text}]")
        if sig_c:
            lines.append(f"    return {name}")
        return "\n".join(lines) + "\n"

    def _emit_c(self, name, sig_in, sig_c, outputs, live) -> str:
        params = [f"const double *restrict {a}" for a, _ in sig_in + sig_c] + ["double *restrict out"]
        lines = [f"void {name}({', '.join(params)})", "{"]
        ref: dict[int, str] = {}

        def operand(x):
            return ref[x.uid] if isinstance(x, Sym) else _c_literal(x)

        for s in self._ordered(live):
            if s.op == "in":
                arg, idx = _split_slot(s.name)
                ref[s.uid] = f"{arg}[{idx}]"
                continue
            e = [operand(x) for x in s.args]
            if s.op == "neg":
                expr = f"-{e[0]}"
            elif s.op in _MATH:
                expr = f"{s.op}({', '.join(e)})"
            elif s.op == "select":
                expr = f"{e[0]} ? {e[1]} : {e[2]}"
            else:
                expr = f"{e[0]} {s.op} {e[1]}"
            ctype = "int" if s.is_condition else "double"
            lines.append(f"    const {ctype} t{s.uid} = {expr};")
            ref[s.uid] = f"t{s.uid}"
        for k, o in enumerate(outputs):
            lines.append(f"    out[{k}] = {operand(o)};")
        lines.append("}")
        return "\n".join(lines) + "\n"


def _unpack_names(aname, size):
    names = [f"{aname}{k}" for k in range(size)]
    if not names:
        return "_"
    return ", ".join(names) + ("," if size == 1 else "")


def _split_slot(local: str):
    i = len(local)
    while local[i - 1].isdigit():
        i -= 1
    return local[:i], int(local[i:])


def _py_literal(x: float) -> str:
    x = float(x)
    if not math.isfinite(x):
        raise CodegenError(f"cannot emit the non-finite constant {x!r}")
    return repr(x) if not math.copysign(1.0, x) < 0.0 else f"({x!r})"


def c_double(x: float) -> str:
    """The exact double ``x`` as C source: hexadecimal, whatever the C library's decimal
    parsing (a negative one, -0.0 too, in parentheses); ``INFINITY`` and ``NAN`` by name."""
    x = float(x)
    if math.isnan(x):
        return "NAN"
    if math.isinf(x):
        return "INFINITY" if x > 0 else "(-INFINITY)"
    return x.hex() if math.copysign(1.0, x) > 0 else f"(-{(-x).hex()})"


def _c_literal(x: float) -> str:
    """A kernel's constant: :func:`c_double` of a finite ``x`` (a kernel has no non-finite one)."""
    if not math.isfinite(float(x)):
        raise CodegenError(f"cannot emit the non-finite constant {x!r}")
    return c_double(x)


def c_string(s: str) -> str:
    """A C string literal of ``s`` (UTF-8, escaped; no trigraphs)."""
    out = []
    for b in s.encode("utf-8"):
        ch = chr(b)
        if ch in '"\\':
            out.append("\\" + ch)
        elif ch == "?":
            out.append("\\?")  # no trigraph can form
        elif 0x20 <= b < 0x7F:
            out.append(ch)
        else:
            out.append(f"\\{b:03o}")
    return '"' + "".join(out) + '"'


def c_array(ctype: str, name: str, items, per_line: int = 8, static: bool = False) -> str:
    """``const <ctype> name[] = {...};`` (one placeholder 0 for an empty array: C has none)."""
    body = list(items) or ["0"]
    lines = [", ".join(body[i:i + per_line]) for i in range(0, len(body), per_line)]
    qual = "static " if static else ""
    return f"{qual}const {ctype} {name}[{len(body)}] = {{\n    " + ",\n    ".join(lines) + "\n};\n"


# ---------------------------------------------------------------------------------------------
# Kernel sources and libraries.
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class KernelSource:
    """One traced kernel: its signature and its Python and C text.

    Attributes
    ----------
    name : str
    inputs, constants : tuple of (str, int)
        Argument names and lengths, in call order (constants are bound once).
    n_out : int
    ret : {"list", "scalar", "pack"}
    python, c : str
        The generated functions (``_make_<name>(constants...)`` returns the Python kernel when
        there are constants).
    folded : dict of str to list of int
        Per constant vector, the slots traced as zero.
    """

    name: str
    inputs: tuple
    constants: tuple
    n_out: int
    ret: str
    python: str
    c: str
    folded: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"name": self.name, "inputs": [list(a) for a in self.inputs],
                "constants": [list(a) for a in self.constants], "n_out": self.n_out,
                "ret": self.ret, "python": self.python, "c": self.c, "folded": self.folded}

    @classmethod
    def from_json(cls, d: dict) -> "KernelSource":
        return cls(name=d["name"], inputs=tuple((a, int(n)) for a, n in d["inputs"]),
                   constants=tuple((a, int(n)) for a, n in d["constants"]), n_out=int(d["n_out"]),
                   ret=d["ret"], python=d["python"], c=d["c"],
                   folded={k: [int(i) for i in v] for k, v in d["folded"].items()})

    def check_constants(self, values: dict) -> dict:
        """The constant vectors as lists of floats, checked against the traced structure.

        Raises
        ------
        StructureError
            A vector is missing, has the wrong length, or is nonzero where the kernel folded a zero.
        """
        out = {}
        for aname, size in self.constants:
            if aname not in values:
                raise StructureError(f"kernel {self.name}: constant vector {aname!r} not given")
            v = [float(x) for x in values[aname]]
            if len(v) != size:
                raise StructureError(f"kernel {self.name}: constant vector {aname!r} has "
                                     f"{len(v)} values, the kernel was traced for {size}")
            bad = [i for i in self.folded.get(aname, ()) if v[i] != 0.0]
            if bad:
                raise StructureError(
                    f"kernel {self.name}: constant {aname}[{bad[0]}] = {v[bad[0]]!r} is nonzero "
                    f"where the kernel was traced for a zero ({len(bad)} such slot(s)); trace the "
                    f"kernel again for this structure")
            out[aname] = v
        return out


@dataclass(frozen=True)
class CFunction:
    """C text generated outside the tracer, compiled into a library beside its kernels.

    Attributes
    ----------
    name : str
        The exported symbol (:meth:`KernelLibrary.c_function`); the text may define static
        helpers too.
    c : str
        The C text, a part of the library's one translation unit (``<math.h>`` is included
        before it; it includes what else it needs).

    It has no Python form in the library: whoever generates it keeps the Python it stands for
    (the reference, and the fallback without a compiler) and a test holding the two together.
    """

    name: str
    c: str


def _split_sources(sources, tag):
    """``(kernels by name, C functions by name)`` of a library's sources; names are unique."""
    kernels, cfuncs = {}, {}
    for s in sources:
        if s.name in kernels or s.name in cfuncs:
            raise CodegenError(f"library {tag}: two sources named {s.name!r}")
        (cfuncs if isinstance(s, CFunction) else kernels)[s.name] = s
    return kernels, cfuncs


def _library_python(kernels) -> str:
    return "\n\n".join(s.python for s in kernels)


@dataclass(frozen=True)
class FoldedSlot:
    """A constant slot that a kernel folds to zero, traced back to the parameters of a setup
    kernel (:func:`folded_table`).

    Attributes
    ----------
    vector : str
        The constant vector of the step kernel (e.g. ``"chain"``).
    slot : int
        Index in that vector.
    index : int
        Index of the same value in the setup kernel's output.
    params : tuple of str
        The setup inputs (parameters) the slot's expression depends on: a parameter set that
        makes the slot nonzero is refused naming these. Empty: the zero is structural (a
        product with a literal zero), no parameter value can move it.
    """

    vector: str
    slot: int
    index: int
    params: tuple


def folded_table(tracer: "Tracer", outputs, layout, kernels, names: dict) -> tuple:
    """The :class:`FoldedSlot` of every constant slot that ``kernels`` fold.

    Parameters
    ----------
    tracer : Tracer
        The tracer of the setup kernel whose ``outputs`` are the constant vectors.
    outputs : sequence
        The setup kernel's outputs.
    layout : sequence of (str, int, int)
        ``(vector, start, size)`` of the constant vectors in ``outputs``.
    kernels : sequence of KernelSource
        The step kernels whose :attr:`KernelSource.folded` slots are looked up.
    names : dict of str to sequence of str
        Per input argument of the setup kernel, the names of its slots (the parameters).
    """
    deps = tracer.dependencies(outputs)
    out = []
    for vector, start, _ in layout:
        for k in sorted({k for src in kernels for k in src.folded.get(vector, ())}):
            i = start + k
            out.append(FoldedSlot(vector, k, i, tuple(names[a][j] for a, j in deps[i])))
    return tuple(out)


def cache_dir() -> Path:
    """Where compiled kernels are kept: ``$UAVARM_CACHE``, else ``$XDG_CACHE_HOME/uavarm`` or
    ``~/.cache/uavarm`` (``%LOCALAPPDATA%\\uavarm`` on Windows), subfolder ``kernels``."""
    root = os.environ.get("UAVARM_CACHE")
    if root:
        return Path(root) / "kernels"
    if sys.platform == "win32":
        base = os.environ.get("LOCALAPPDATA") or str(Path.home() / "AppData" / "Local")
    else:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "uavarm" / "kernels"


def backend_choice() -> str:
    """``UAVARM_KERNELS``: ``"auto"`` (default: C if possible), ``"c"`` or ``"python"``."""
    v = os.environ.get("UAVARM_KERNELS", "auto").strip().lower() or "auto"
    if v not in ("auto", "c", "python"):
        raise CodegenError(f"UAVARM_KERNELS={v!r}: expected 'auto', 'c' or 'python'")
    return v


def find_compiler():
    """The C compiler command (``$CC``, else ``cc``, ``gcc`` or ``clang`` on the path), or None."""
    import shutil  # here, not at the top: shutil (with bz2, lzma) is a few ms of an FMU's first import

    cc = os.environ.get("CC")
    if cc:
        return cc.split()
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return [path]
    return None


def _so_suffix():
    return ".dll" if sys.platform == "win32" else ".dylib" if sys.platform == "darwin" else ".so"


def _library_c(sources) -> str:
    body = "\n".join(s.c for s in sources)
    return (f"/* Generated by uavarm_core.codegen (format {FORMAT}); do not edit. */\n"
            "#include <math.h>\n\n" + body)


def _sha256(data: bytes = b""):
    # Imported here: an FMU that loads shipped kernels hashes nothing (its first instance
    # pays every import of the core).
    import hashlib

    return hashlib.sha256(data)


def _c_hash(c_text: str) -> str:
    h = _sha256()
    h.update(c_text.encode("utf-8") + b"\0" + " ".join(C_FLAGS).encode("utf-8"))
    return h.hexdigest()[:24]


def compile_shared(c_text: str, target: Path, compiler=None) -> Path:
    """Compile ``c_text`` into the shared object ``target`` (written atomically).

    Raises
    ------
    CodegenError
        No compiler, or the compiler failed (its output in the message).
    """
    import subprocess  # only to compile (see _sha256)
    import tempfile

    cc = compiler or find_compiler()
    if cc is None:
        raise CodegenError("no C compiler found (set CC, or install cc/gcc/clang)")
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="uavarm_cc_", dir=target.parent) as tmp:
        src = Path(tmp) / "kernels.c"
        src.write_text(c_text, encoding="utf-8")
        obj = Path(tmp) / ("k" + _so_suffix())
        cmd = [*cc, *C_FLAGS, "-o", str(obj), str(src), "-lm"]
        try:
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise CodegenError(f"C compiler {cc[0]} could not run: {exc}") from exc
        if res.returncode != 0:
            raise CodegenError(f"C compiler failed ({' '.join(cmd[:-3])} ...):\n{res.stderr[-2000:]}")
        os.replace(obj, target)
    return target


_CDLLS: dict[str, ctypes.CDLL] = {}


class KernelLibrary:
    """Kernel sources with a backend: one compiled C object, or the generated Python.

    Parameters
    ----------
    sources : sequence of KernelSource and CFunction
    tag : str
        Names the cached object file (``<tag>-<hash>.so``), for people looking at the cache.
    backend : {"auto", "c", "python"}, optional
        Default :func:`backend_choice` (the ``UAVARM_KERNELS`` environment variable). ``"auto"``
        falls back to Python when no C object can be had.
    prebuilt : path, optional
        A shared object compiled from these sources (:func:`write_bundle`); used when it exists
        and no compiler is needed then.
    compile : bool
        Whether a missing object may be compiled (into :func:`cache_dir`).
    texts : (str, callable), optional
        For sources without their texts (a bundle): the C hash and ``load(kind)`` giving the
        library's ``"c"`` or ``"python"`` text when needed.

    Attributes
    ----------
    backend : str
        ``"c"`` or ``"python"``: what :meth:`bind` gives.
    reason : str
        Why the Python backend was chosen (empty for C).
    """

    def __init__(self, sources, tag: str = "kernels", backend: str | None = None,
                 prebuilt=None, compile: bool = True, *, texts=None):
        sources = list(sources)
        self._ordered = sources  # the C text follows the given order
        self.sources, self.c_functions = _split_sources(sources, tag)
        self.tag = tag
        # texts: (c_hash, load) for a bundle, whose texts are read only when needed.
        if texts is None:
            self.c_hash = _c_hash(_library_c(sources))
            self._load_text = self._joined_text
        else:
            self.c_hash, self._load_text = texts
        self._py_ns = None
        self._cdll = None
        self.reason = ""
        want = backend or backend_choice()
        if want not in ("auto", "c", "python"):
            raise CodegenError(f"backend {want!r}: expected 'auto', 'c' or 'python'")
        if want == "python":
            self.backend, self.reason = "python", "Python kernels requested"
            return
        try:
            self._cdll = self._load_c(prebuilt, compile)
            self.backend = "c"
        except CodegenError as exc:
            if want == "c":
                raise
            self.backend, self.reason = "python", str(exc)

    def _joined_text(self, kind: str) -> str:
        if kind == "c":
            return _library_c(self._ordered)
        return _library_python(self.sources.values())

    @property
    def c_text(self) -> str:
        """The C source of the library (one translation unit)."""
        return self._load_text("c")

    def _load_c(self, prebuilt, may_compile):
        path = None
        if prebuilt is not None and Path(prebuilt).is_file():
            path = Path(prebuilt)
        else:
            path = cache_dir() / f"{self.tag}-{self.c_hash}{_so_suffix()}"
            if not path.is_file():
                if not may_compile:
                    raise CodegenError(f"library {self.tag}: no compiled object and compiling is off")
                compile_shared(self._load_text("c"), path)
        key = str(path.resolve())
        lib = _CDLLS.get(key)
        if lib is None:
            try:
                lib = ctypes.CDLL(key)
            except OSError as exc:
                raise CodegenError(f"cannot load {path}: {exc}") from exc
            _CDLLS[key] = lib
        return lib

    def accepts(self, constants: dict) -> bool:
        """Whether every kernel serves these constant vectors (see :meth:`KernelSource.check_constants`)."""
        try:
            for src in self.sources.values():
                src.check_constants({a: constants[a] for a, _ in src.constants if a in constants})
        except StructureError:
            return False
        return True

    def python_namespace(self) -> dict:
        """The executed generated Python of all kernels (compiled on first use)."""
        if self._py_ns is None:
            text = self._load_text("python")
            filename = f"<uavarm_core.codegen {self.tag} {self.c_hash}>"
            # Registered so that tracebacks and inspect show the generated lines.
            linecache.cache[filename] = (len(text), None, text.splitlines(True), filename)
            ns = {f"_{k}": f for k, f in _MATH.items()}
            for s in self.sources.values():
                if s.ret == "pack":
                    ns[f"_pack{s.n_out}"] = struct.Struct(f"={s.n_out}d").pack
            exec(compile(text, filename, "exec"), ns)
            self._py_ns = ns
        return self._py_ns

    def bind(self, name: str, backend: str | None = None, **constants):
        """The kernel ``name`` as a callable ``f(*inputs)`` with its constant vectors bound.

        Each input is a sequence of floats of the declared length. The result is a list of
        floats (``ret="list"``), a float (``"scalar"``) or native-order packed doubles
        (``"pack"``: ``bytes`` from C, from Python too).

        Parameters
        ----------
        name : str
        backend : {"c", "python"}, optional
            Force one backend for this kernel (``"c"`` only when the library has it).
        **constants : sequence of float
            One vector per constant argument.

        Raises
        ------
        StructureError
            See :meth:`KernelSource.check_constants`.
        """
        src = self.sources.get(name)
        if src is None:
            raise CodegenError(f"library {self.tag} has no kernel {name!r}; it has {sorted(self.sources)}")
        consts = src.check_constants(constants)
        use = backend or self.backend
        if use == "c" and self._cdll is None:
            raise CodegenError(f"library {self.tag} has no C backend: {self.reason}")
        if use == "python":
            fn = self.python_namespace()[f"_make_{name}" if src.constants else name]
            return fn(*(consts[a] for a, _ in src.constants)) if src.constants else fn
        return _bind_c(getattr(self._cdll, name), src, consts)

    def c_function(self, name: str):
        """The ``ctypes`` function of the :class:`CFunction` ``name`` (its ``argtypes`` and
        ``restype`` are the caller's to set), or None when the library runs its Python.

        Raises
        ------
        CodegenError
            The library has no C function of that name, or its object lacks the symbol.
        """
        if name not in self.c_functions:
            raise CodegenError(f"library {self.tag} has no C function {name!r}; it has {sorted(self.c_functions)}")
        if self.backend != "c":
            return None
        try:
            return getattr(self._cdll, name)
        except AttributeError as exc:
            raise CodegenError(f"library {self.tag}: its object has no symbol {name!r}") from exc


class LibraryCache:
    """Kernel libraries traced in this process, found again for new constant values.

    :meth:`get` returns the first library of a group (e.g. one chain's joint count and axes and
    one backend) that accepts the constants: a kernel traced with a nonzero value serves a zero
    there too, so a parameter sweep traces once per structure.
    """

    def __init__(self):
        self._groups: dict = {}

    def get(self, group, constants: dict, build) -> KernelLibrary:
        """The cached library of ``group`` that accepts ``constants``, else ``build()`` (kept)."""
        libs = self._groups.setdefault(group, [])
        for lib in libs:
            if lib.accepts(constants):
                return lib
        lib = build()
        libs.append(lib)
        return lib

    def __len__(self) -> int:
        return sum(len(v) for v in self._groups.values())

    def clear(self) -> None:
        self._groups.clear()


def _bind_c(cfn, src: KernelSource, consts: dict):
    """A Python closure that fills the input buffers, calls ``cfn`` and reads the outputs."""
    cfn.restype = None
    cfn.argtypes = None  # ctypes arrays are passed as pointers; no per-call conversion
    ns = {"_fn": cfn}
    names = [a for a, _ in src.inputs]
    lines = [f"def {src.name}({', '.join(names)}):"]
    call = []
    for aname, size in src.inputs:
        ns[f"_b_{aname}"] = (ctypes.c_double * max(size, 1))()
        if size:
            # struct's pack_into fills the buffer about twice as fast as a ctypes slice assignment.
            ns[f"_p_{aname}"] = struct.Struct(f"={size}d").pack_into
            lines.append(f"    _p_{aname}(_b_{aname}, 0, *{aname})")
        call.append(f"_b_{aname}")
    for aname, size in src.constants:
        buf = (ctypes.c_double * max(size, 1))()
        buf[:size] = consts[aname]
        ns[f"_k_{aname}"] = buf
        call.append(f"_k_{aname}")
    ns["_out"] = (ctypes.c_double * max(src.n_out, 1))()
    # A double view of the output buffer: tolist() reads it faster than a ctypes slice.
    ns["_out_list"] = memoryview(ns["_out"]).cast("B").cast("d")[:src.n_out].tolist
    call.append("_out")
    lines.append(f"    _fn({', '.join(call)})")
    if src.ret == "scalar":
        lines.append("    return _out[0]")
    elif src.ret == "pack":
        lines.append("    return bytes(_out)")
    else:
        lines.append("    return _out_list()")
    exec("\n".join(lines) + "\n", ns)
    return ns[src.name]


# ---------------------------------------------------------------------------------------------
# Bundles: a library written to a folder, with its compiled object, for shipping in an FMU.
# ---------------------------------------------------------------------------------------------

def write_bundle(folder, name: str, sources, compile: bool = True) -> dict:
    """Write the library ``name`` to ``folder``: ``<name>.json`` (signatures and structure of
    the kernels, and the names of its :class:`CFunction` sources if any), ``<name>.py`` (the
    kernels' Python, the fallback), ``<name>.c`` (all the C) and, when ``compile`` and a compiler
    is found, ``<name>.so`` (the platform's suffix).

    Returns
    -------
    dict
        ``{"files": [...], "compiled": bool, "reason": str}`` (``reason``: why not compiled).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    sources = list(sources)
    kernels, cfuncs = _split_sources(sources, name)
    c_text = _library_c(sources)
    py_text = _library_python(kernels.values())
    meta = []
    for s in kernels.values():
        d = s.to_json()
        del d["python"], d["c"]
        meta.append(d)
    manifest = {"format": FORMAT, "name": name, "c_hash": _c_hash(c_text),
                "python_hash": _sha256(py_text.encode("utf-8")).hexdigest()[:24],
                "kernels": meta}
    if cfuncs:  # only then: a bundle of kernels alone is written as before
        manifest["c_functions"] = sorted(cfuncs)
    files = [f"{name}.json", f"{name}.py", f"{name}.c"]
    (folder / files[0]).write_text(json.dumps(manifest, sort_keys=True, indent=1) + "\n", encoding="utf-8")
    (folder / files[1]).write_text(py_text, encoding="utf-8")
    (folder / files[2]).write_text(c_text, encoding="utf-8")
    compiled, reason = False, ""
    if compile:
        try:
            # Through the compile cache: rebuilding unchanged kernels costs a copy.
            cached = cache_dir() / f"{name}-{manifest['c_hash']}{_so_suffix()}"
            if not cached.is_file():
                compile_shared(c_text, cached)
            import shutil

            shutil.copyfile(cached, folder / f"{name}{_so_suffix()}")
            files.append(f"{name}{_so_suffix()}")
            compiled = True
        except CodegenError as exc:
            reason = str(exc)
    else:
        reason = "compiling switched off"
    return {"files": files, "compiled": compiled, "reason": reason}


_BUNDLES: dict = {}


def load_bundle(folder, name: str, backend: str | None = None) -> KernelLibrary:
    """The library ``name`` written by :func:`write_bundle` into ``folder`` (loaded once per
    process): its shipped object when present and loadable, else the Python kernels (compiled
    into :func:`cache_dir` only when the object is missing and a compiler is found). The
    kernel texts are read only when needed (the Python on the first Python kernel).

    Raises
    ------
    CodegenError
        The manifest is missing, of another format, or the texts do not match it.
    """
    folder = Path(folder).resolve()
    want = backend or backend_choice()
    key = (str(folder), name, want)
    lib = _BUNDLES.get(key)
    if lib is not None:
        return lib
    path = folder / f"{name}.json"
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise CodegenError(f"kernel bundle {path}: {exc}") from exc
    if manifest.get("format") != FORMAT:
        raise CodegenError(f"kernel bundle {path} has format {manifest.get('format')!r}, "
                           f"this code reads {FORMAT}")
    sources = [KernelSource.from_json({**d, "python": None, "c": None}) for d in manifest["kernels"]]
    # Their text is in <name>.c with the kernels' (checked by the manifest's hash when read).
    sources += [CFunction(n, None) for n in manifest.get("c_functions", ())]

    def load_text(kind):
        f = folder / f"{name}.{'c' if kind == 'c' else 'py'}"
        try:
            text = f.read_text(encoding="utf-8")
        except OSError as exc:
            raise CodegenError(f"kernel bundle {folder}: {exc}") from exc
        got = (_c_hash(text) if kind == "c"
               else _sha256(text.encode("utf-8")).hexdigest()[:24])
        if got != manifest["c_hash" if kind == "c" else "python_hash"]:
            raise CodegenError(f"kernel bundle {f}: the text does not match its manifest")
        return text

    lib = KernelLibrary(sources, tag=name, backend=want, prebuilt=folder / f"{name}{_so_suffix()}",
                        texts=(manifest["c_hash"], load_text))
    _BUNDLES[key] = lib
    return lib

def shipped_bundle(resources, bundle: str, what: str):
    """``(library, note)``: the kernel bundle ``bundle`` that an FMU ships in
    ``<resources>/kernels`` (:func:`write_bundle`), None without one, and why it cannot be used
    (empty when it can; ``what`` names the kernels in the note, e.g. "plant"). Every slave loads
    its kernels so, from its instance's own resources folder: a host may have unpacked the same
    FMU before and deleted that folder since."""
    folder = Path(resources) / "kernels"
    if not (folder / f"{bundle}.json").is_file():
        return None, ""
    try:
        return load_bundle(folder, bundle), ""
    except CodegenError as exc:
        return None, f"the shipped {what} kernels cannot be used ({exc}); traced again"

