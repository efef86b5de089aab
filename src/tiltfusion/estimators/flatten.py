"""Python functions that work on small arrays -> flat scalar code, for numba and for C.

A filter's step is written as real Python functions on small arrays (readable, run as they
are by the tests). This module turns one of them into straight-line scalar code, which
numba compiles (:func:`kernel_source`: the arrays' elements in locals, so in registers) and
:func:`tiltfusion.export.codegen.to_c` translates (:func:`flatten`):

* calls of the other functions are inlined first, by the one rewriter (:mod:`.rewrite`, its
  rule 2 with C's locals): the parameters replaced by the arguments (names, constants, elements
  or arithmetic on those), the callee's ``return`` (its last statement) assigned to the call's
  targets; the callee's locals share the caller's names, as C function-level locals do (but one
  an argument reads, which gets its own); the flags ``fixed`` are its rule 1;
* ``for v in range(...)`` over constants is unrolled; integer arithmetic on constants, module
  constants (``QW``, ``N_ERR``, ...) and ``len`` of constant tuples are folded; ``if`` on a
  constant keeps the branch taken (the flags);
* arrays become names: a root array maps each index to a name (``x[0]`` -> ``qw``), a view
  (``P = x[9:58].reshape((7, 7))``, ``d = w[5:12]``) maps onto its root, so ``P[0, 2]`` is
  ``x[9 + 2]``'s name; assignments of a name to itself disappear.

Anything else is refused with a :class:`ParameterError` naming the function and the line.
"""

from __future__ import annotations

import ast
import copy
import inspect
import textwrap
from dataclasses import dataclass

from tiltfusion.errors import ParameterError

from .rewrite import SpecializeError, _Substitute, rewritten

__all__ = ["flatten", "kernel_source"]


@dataclass
class _View:
    root: str
    offset: int
    ncols: int | None  # None: a vector


class _Flattener:
    def __init__(self, functions: dict[str, ast.FunctionDef], constants: dict, roots: dict[str, tuple[str, ...]]):
        self.functions = functions
        self.constants = constants
        self.roots = roots
        self.views: dict[str, _View] = {}
        self.where = ""
        self.returns = False  # the entry's own loops and returns are kept (a kernel's, not C's)

    def fail(self, node: ast.AST, what: str):
        raise ParameterError(f"cannot flatten {self.where} (line {getattr(node, 'lineno', '?')}): {what}")

    # -- expressions: substitute, fold, scalarise
    def expr(self, e: ast.expr, env: dict[str, ast.expr]) -> ast.expr:
        e = _Substitute(env).visit(copy.deepcopy(e))
        return self._fold(e)

    def _fold(self, e: ast.expr) -> ast.expr:
        flattener = self

        class Fold(ast.NodeTransformer):
            def visit_Name(self, node):
                if isinstance(node.ctx, ast.Load) and node.id in flattener.constants:
                    v = flattener.constants[node.id]
                    if isinstance(v, (bool, int, tuple)):
                        return ast.copy_location(ast.Constant(v), node)
                return node

            def visit_BinOp(self, node):
                self.generic_visit(node)
                if _is_int(node.left) and _is_int(node.right) and type(node.op) in _INT_OPS:
                    return ast.copy_location(ast.Constant(_INT_OPS[type(node.op)](node.left.value,
                                                                                  node.right.value)), node)
                return node

            def visit_Call(self, node):
                self.generic_visit(node)
                f = flattener.functions.get(node.func.id) if isinstance(node.func, ast.Name) else None
                body = [] if f is None else [s for s in f.body if not (isinstance(s, ast.Expr)
                                                                        and isinstance(s.value, ast.Constant))]
                if len(body) == 1 and isinstance(body[0], ast.Return) and all(_is_int(a) for a in node.args):
                    env = dict(zip((a.arg for a in f.args.args), node.args))
                    return flattener._fold(_Substitute(env).visit(copy.deepcopy(body[0].value)))
                if isinstance(node.func, ast.Name) and node.func.id == "len" and len(node.args) == 1 \
                        and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, tuple):
                    return ast.copy_location(ast.Constant(len(node.args[0].value)), node)
                return node

            def visit_Subscript(self, node):
                self.generic_visit(node)
                # a subscript of a constant tuple (PAIRS[m][0])
                if isinstance(node.value, ast.Constant) and isinstance(node.value.value, tuple) \
                        and _is_int(node.slice):
                    return ast.copy_location(ast.Constant(node.value.value[node.slice.value]), node)
                name = flattener.scalar(node)
                return ast.copy_location(ast.Name(name, node.ctx), node) if name else node

        return Fold().visit(e)

    def scalar(self, node: ast.Subscript) -> str | None:
        """The name of an array element, or None if ``node`` is not one of the arrays'."""
        if not isinstance(node.value, ast.Name):
            return None
        arr = node.value.id
        idx = node.slice.elts if isinstance(node.slice, ast.Tuple) else [node.slice]
        if arr not in self.views and arr not in self.roots:
            return None
        if not all(_is_int(i) for i in idx):
            self.fail(node, f"the index of {ast.unparse(node)!r} is not a constant")
        idx = [i.value for i in idx]
        if arr in self.views:
            v = self.views[arr]
            if (v.ncols is None) != (len(idx) == 1):
                self.fail(node, f"{ast.unparse(node)!r}: wrong number of indices")
            flat = v.offset + (idx[0] if v.ncols is None else idx[0] * v.ncols + idx[1])
            arr = v.root
        else:
            if len(idx) != 1:
                self.fail(node, f"{ast.unparse(node)!r}: a root array has one index")
            flat = idx[0]
        names = self.roots[arr]
        if not 0 <= flat < len(names):
            self.fail(node, f"{ast.unparse(node)!r} is out of range")
        return names[flat]

    def view(self, value: ast.expr) -> _View | None:
        """``arr``, ``arr[a:b]`` or ``arr[a:b].reshape((r, c))`` of a root or a view (folded)."""
        if isinstance(value, ast.Name):
            if value.id in self.views:
                return self.views[value.id]
            return _View(value.id, 0, None) if value.id in self.roots else None
        ncols = None
        if isinstance(value, ast.Call) and isinstance(value.func, ast.Attribute) and value.func.attr == "reshape":
            shape = value.args[0] if len(value.args) == 1 else None
            if not (isinstance(shape, ast.Tuple) and len(shape.elts) == 2 and all(_is_int(s) for s in shape.elts)):
                return None
            ncols = shape.elts[1].value
            value = value.func.value
        if not (isinstance(value, ast.Subscript) and isinstance(value.slice, ast.Slice)
                and isinstance(value.value, ast.Name)):
            return None
        base = value.value.id
        lo = value.slice.lower
        if not (lo is None or _is_int(lo)):
            return None
        offset = 0 if lo is None else lo.value
        if base in self.views:
            if self.views[base].ncols is not None:
                return None
            return _View(self.views[base].root, self.views[base].offset + offset, ncols)
        if base in self.roots:
            return _View(base, offset, ncols)
        return None

    # -- statements
    def stmts(self, body: list[ast.stmt], env: dict[str, ast.expr]) -> list[ast.stmt]:
        out: list[ast.stmt] = []
        for s in body:
            for new in self.stmt(s, env):
                if out and _repeats(out[-1], new):
                    continue  # P[i, j] = v; P[j, i] = v: one name, said once
                out.append(new)
        return out

    def stmt(self, s: ast.stmt, env: dict[str, ast.expr]) -> list[ast.stmt]:
        if isinstance(s, ast.Expr):
            if isinstance(s.value, ast.Constant) and isinstance(s.value.value, str):
                return []  # a docstring
            if isinstance(s.value, ast.Call) and isinstance(s.value.func, ast.Name) and s.value.func.id in _IGNORED:
                return []
            self.fail(s, "an expression statement")
        if isinstance(s, ast.Pass):
            return []
        if isinstance(s, ast.Assign):
            if len(s.targets) == 1 and isinstance(s.targets[0], ast.Name):
                v = self.view(self._fold(_Substitute(env).visit(copy.deepcopy(s.value))))
                if v is not None:
                    self.views[s.targets[0].id] = v
                    return []
            targets = [self.target(t, env) for t in s.targets]
            return _assignments(targets, self.expr(s.value, env), s)
        if isinstance(s, ast.If):
            test = self.expr(s.test, env)
            if isinstance(test, ast.Constant):
                return self.stmts(s.body if test.value else s.orelse, env)
            node = ast.If(test=test, body=self.stmts(s.body, env) or [ast.Pass()], orelse=self.stmts(s.orelse, env))
            return [ast.copy_location(node, s)]
        if isinstance(s, ast.Return) and self.returns:
            return [ast.copy_location(ast.Return(self.expr(s.value, env)), s)]
        if isinstance(s, ast.For):
            rng = self.expr(s.iter, env)
            if not (isinstance(s.target, ast.Name) and isinstance(rng, ast.Call) and isinstance(rng.func, ast.Name)
                    and rng.func.id == "range" and not s.orelse):
                self.fail(s, "a loop that is not over a range")
            if not all(_is_int(a) for a in rng.args):
                if not self.returns:
                    self.fail(s, "a loop that is not over a range of constants")
                node = ast.For(s.target, rng, self.stmts(s.body, env) or [ast.Pass()], [])
                return [ast.copy_location(node, s)]
            out = []
            for v in range(*(a.value for a in rng.args)):
                out.extend(self.stmts(s.body, {**env, s.target.id: ast.Constant(v)}))
            return out
        self.fail(s, f"the statement {type(s).__name__}")

    def target(self, t: ast.expr, env) -> ast.expr:
        if isinstance(t, ast.Name):
            if t.id in env:
                self.fail(t, f"assigns to its parameter {t.id!r}")
            return t
        if isinstance(t, ast.Tuple):
            return ast.Tuple([self.target(e, env) for e in t.elts], ast.Store())
        if isinstance(t, ast.Subscript):
            e = self.expr(ast.Subscript(t.value, t.slice, ast.Load()), env)
            if isinstance(e, ast.Subscript):  # an element of an array that stays one (an output)
                e.ctx = ast.Store()
                return e
            return ast.Name(e.id, ast.Store())
        self.fail(t, f"the target {ast.unparse(t)!r}")


_IGNORED = {"literally"}  # numba's: a call that only tells numba to compile per value
_INT_OPS = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b, ast.Mult: lambda a, b: a * b}


def _is_int(e) -> bool:
    return isinstance(e, ast.Constant) and type(e.value) is int


def _assignments(targets: list[ast.expr], value: ast.expr, at: ast.AST) -> list[ast.stmt]:
    """``targets = value`` without the parts that assign a name to itself."""
    if len(targets) == 1 and isinstance(targets[0], ast.Tuple):
        t = targets[0]
        if not (isinstance(value, ast.Tuple) and len(value.elts) == len(t.elts)):
            raise ParameterError(f"cannot flatten (line {getattr(at, 'lineno', '?')}): a tuple target needs a tuple "
                                 f"of as many values")
        pairs = [(a, b) for a, b in zip(t.elts, value.elts) if not _same(a, b)]
        if not pairs:
            return []
        if len(pairs) == 1:
            return [ast.copy_location(ast.Assign([pairs[0][0]], pairs[0][1]), at)]
        node = ast.Assign([ast.Tuple([a for a, _ in pairs], ast.Store())], ast.Tuple([b for _, b in pairs], ast.Load()))
        return [ast.copy_location(node, at)]
    targets = [t for t in targets if not _same(t, value)]
    return [ast.copy_location(ast.Assign(targets, value), at)] if targets else []


def _repeats(before: ast.stmt, s: ast.stmt) -> bool:
    """``s`` is ``before`` again, and ``before`` did not change what ``s`` reads."""
    if not (isinstance(s, ast.Assign) and isinstance(before, ast.Assign) and ast.dump(s) == ast.dump(before)):
        return False
    targets = {n.id for t in s.targets for n in ast.walk(t) if isinstance(n, ast.Name)}
    return not any(isinstance(n, ast.Name) and n.id in targets for n in ast.walk(s.value))


def _same(target: ast.expr, value: ast.expr) -> bool:
    return isinstance(target, ast.Name) and isinstance(value, ast.Name) and target.id == value.id


def _parse(module):
    tree = ast.parse(textwrap.dedent(inspect.getsource(module)))
    functions = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
    constants = {k: v for k, v in vars(module).items()
                 if isinstance(v, (bool, int, tuple)) and not k.startswith("__")}
    return functions, constants


def _body(f: ast.FunctionDef) -> list[ast.stmt]:
    return [s for s in f.body if not (isinstance(s, ast.Expr) and isinstance(s.value, ast.Constant))]


def _inlined(module, entry: str, fixed: dict) -> ast.FunctionDef:
    """``module.entry`` with ``fixed`` folded in and every call of the module's functions (and of
    tiltfusion's it imports, e.g. ``next_dt``) inlined as a statement, by the rewriter's rules
    with C's locals (:func:`.rewrite.rewritten`)."""
    functions = {n: f for n, f in vars(module).items()  # its own and those it takes from tiltfusion
                 if inspect.isfunction(f) and f.__module__.split(".")[0] == "tiltfusion" and n != entry}
    try:
        return rewritten(getattr(module, entry), fixed, functions, c_locals=True)
    except SpecializeError as e:
        raise ParameterError(f"cannot flatten {entry}(): {e}") from None


def flatten(module, entry: str, roots: dict[str, tuple[str, ...]], fixed: dict | None = None) -> str:
    """The body of ``module.entry`` as flat scalar Python source (see the module doc), for C.

    roots: the arrays ``entry`` takes, each with the name of every element
    fixed:  parameters of ``entry`` fixed to constants (the flags)
    Functions called are looked up among ``module``'s; its int, bool and tuple globals are
    the constants folded. The final ``return`` is left out: what it returns are names."""
    functions, constants = _parse(module)
    fl = _Flattener(functions, constants, roots)
    fl.where = f"{entry}()"
    body = _body(_inlined(module, entry, fixed or {}))
    if body and isinstance(body[-1], ast.Return):
        body = body[:-1]
    return ast.unparse(ast.Module(fl.stmts(body, {}), type_ignores=[])) + "\n"


def kernel_source(module, entry: str, root: str | None = None, names: tuple[str, ...] = (),
                  persistent: frozenset[str] | set[str] = frozenset(), fixed: dict | None = None,
                  name: str | None = None) -> str:
    """``module.entry`` as one function ``name`` of flat scalar code, for numba: the calls
    inlined, the loops over constants unrolled, the array ``root`` (its elements ``names``)
    in locals, those in ``persistent`` loaded at the start and stored back before the final
    ``return`` (an early one, inside a loop, leaves ``root`` as it was); ``fixed``
    parameters dropped from the signature. The entry's own loops over other ranges stay."""
    functions, constants = _parse(module)
    fl = _Flattener(functions, constants, {root: names} if root else {})
    fl.where = f"{entry}()"
    fixed = fixed or {}
    f = _inlined(module, entry, fixed)
    body = _body(f)
    ret = body.pop() if body and isinstance(body[-1], ast.Return) else None
    fl.returns = True
    stmts = fl.stmts(body, {})
    final = fl.expr(ret.value, {}) if ret is not None and ret.value is not None else None
    code = ast.Module(stmts + ([ast.Return(final)] if final is not None else []), type_ignores=[])
    used = {n.id for n in ast.walk(code) if isinstance(n, ast.Name)}
    stored = {n.id for n in ast.walk(code) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}
    first = {}
    for i, n in enumerate(names):
        first.setdefault(n, i)
    loads = [f"{n} = {root}[{i}]" for n, i in first.items() if n in persistent and n in used]
    stores = [f"{root}[{i}] = {n}" for i, n in enumerate(names) if n in persistent and n in stored]
    params = [a.arg for a in f.args.args]
    lines = [f"def {name or entry}({', '.join(params)}):"] + ["    " + x for x in loads]
    lines += textwrap.indent(ast.unparse(ast.Module(stmts, type_ignores=[])), "    ").splitlines()
    lines += ["    " + x for x in stores]
    if final is not None:
        lines.append(f"    return {ast.unparse(final)}")
    return "\n".join(lines) + "\n"
