"""The one rewriter: a step written as plain Python functions -> the straight-line code that runs fast.

A filter's step is written once as plain functions (``kalman_step``, ``matched_predict`` and
``matched_update``, ``model_aided_step``, the functions of ``tilt3d_step.py``) with its variants
as flag arguments, and its streaming wrapper as a plain factory that *calls* it. All of them run
as they are (tests and coverage see them). This module makes the fast copies from their source,
by rewriting the syntax tree, never by splicing text, with one set of rules:

1. the names given in ``constants`` (flags, limits) become literals, and the factory's parameters of
   those names are dropped from its signature (the others keep their own defaults);
2. each statement ``a, b, ... = step(x, y, ...)`` (the targets may be nested tuples of names, as
   the returned value is) calling a function of ``inline`` is replaced by that function's body,
   its parameters renamed to the arguments (or bound to a temporary when the body assigns one
   whose argument is not also a result), its ``return`` turned into the assignment, and what that
   body calls inlined in turn. With ``c_locals`` (the 3-D step, for C) a call may also be a
   statement of its own, the callee's locals are the caller's names (as C's function-level
   locals) and its parameters are replaced by the arguments themselves;
3. ``if``/``x if c else y``/``and``/``or``/``not``/comparisons on literals are folded, a local
   assigned a literal once (at the top of a function body) is replaced by it, and ``x * 1.0``,
   ``1.0 * x`` by ``x``: exact in IEEE arithmetic for float ``x``, so every variant gives the bits
   of the general function.

The comments of the functions are kept in the source made (:func:`inline_body`'s text is what
``export-c`` translates, comments and all). Its users: :func:`specialize` (the streaming closures
of the single-axis, the matched and the model-aided filters), :func:`compile_for_numba` (the
single-axis loops and the model-aided step, ``kalman_step`` inlined, for numba's disk cache, and
the matched loop; the single-axis loop's copies run batch, adaptive, recording and over
pointers), :func:`inline_body` (the C of the matched and model-aided filters, ``export/c.py``),
and :mod:`.flatten` (the 3-D step: inlined here, then its small arrays made scalars and its loops
unrolled there). :func:`exec_named` is how generated code meets numba's disk cache, here and for
the flattened 3-D kernels (``tilt3d_compiled.py``).
"""

from __future__ import annotations

import ast
import copy
import hashlib
import inspect
import io
import itertools
import linecache
import operator
import textwrap
import tokenize
from typing import Any, Callable

__all__ = ["specialize", "inline_body", "compile_for_numba", "exec_named", "rewritten", "source_comments", "SpecializeError"]

_FOLD_BINOPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv}
_FOLD_CMPOPS = {ast.Lt: operator.lt, ast.LtE: operator.le, ast.Gt: operator.gt, ast.GtE: operator.ge,
                ast.Eq: operator.eq, ast.NotEq: operator.ne}
_serial = itertools.count()


class SpecializeError(ValueError):
    """The source is outside what :func:`specialize` rewrites (a programming error, not bad input)."""


def source_comments(src: str) -> tuple[dict[int, str], set[int]]:
    """The comments of ``src`` by line, and the lines that hold a comment only."""
    out, whole = {}, set()
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.COMMENT:
            out[tok.start[0]] = tok.string.lstrip("#").strip()
            if tok.line.strip().startswith("#"):
                whole.add(tok.start[0])
    return out, whole


def _function_def(fn: Callable) -> ast.FunctionDef:
    """``fn``'s definition, each statement carrying its comments (``notes``: the comment lines
    just above it and the one at the end of its line; ``else_note`` on an ``if``: the ``else:``'s)."""
    src = textwrap.dedent(inspect.getsource(fn))
    tree = ast.parse(src)
    node = tree.body[0]
    if not isinstance(node, ast.FunctionDef):
        raise SpecializeError(f"{fn.__qualname__}: not a plain function")
    node.decorator_list = []
    comments, whole = source_comments(src)
    lines = src.splitlines()
    for s in ast.walk(node):
        if isinstance(s, ast.stmt) and s is not node:
            notes, k = [], s.lineno - 1
            while k in whole:
                notes.insert(0, comments[k])
                k -= 1
            if s.lineno in comments and s.lineno not in whole:
                notes.append(comments[s.lineno])
            s.notes = notes
            if isinstance(s, ast.If) and s.orelse:
                k = s.orelse[0].lineno - 1
                if lines[k - 1].strip().startswith("else") and k in comments:
                    s.else_note = comments[k]
    return node


def _leaves(node: ast.expr) -> list[ast.expr]:
    """The elements of a (nested) tuple, in order; anything else is one."""
    if isinstance(node, ast.Tuple):
        return [x for e in node.elts for x in _leaves(e)]
    return [node]


def _shape(node: ast.expr):
    return [_shape(e) for e in node.elts] if isinstance(node, ast.Tuple) else None


def _stores(node: ast.AST) -> list[str]:
    return [n.id for n in ast.walk(node) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)]


class _Rename(ast.NodeTransformer):
    def __init__(self, names: dict[str, ast.expr]):
        self.names = names

    def visit_Name(self, node: ast.Name):
        new = self.names.get(node.id)
        if new is None:
            return node
        if isinstance(new, ast.Name):
            return ast.copy_location(ast.Name(new.id, node.ctx), node)
        if not isinstance(node.ctx, ast.Load):
            raise SpecializeError(f"'{node.id}' is a constant here and cannot be assigned")
        return ast.copy_location(ast.Constant(new.value), node)


def _callee(call_stmt: ast.stmt, fn: Callable, returns: bool) -> tuple[list[ast.stmt], ast.expr | None, dict]:
    """``fn``'s body without its docstring and final ``return``, the value returned (None: none)
    and its parameters bound to the call's arguments."""
    call = call_stmt.value
    fdef = _function_def(fn)
    body = list(fdef.body)
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        body = body[1:]  # the docstring
    ret = body.pop().value if body and isinstance(body[-1], ast.Return) else None
    if (returns and ret is None) or any(isinstance(n, ast.Return) for s in body for n in ast.walk(s)):
        raise SpecializeError(f"{fn.__name__}: one return, as the last statement, can be inlined")
    params = [a.arg for a in fdef.args.args]
    if fdef.args.vararg or fdef.args.kwarg or fdef.args.kwonlyargs:
        raise SpecializeError(f"{fn.__name__}: positional parameters only")
    defaults = dict(zip(params[len(params) - len(fdef.args.defaults):], fdef.args.defaults))
    args = dict(zip(params, call.args))
    for kw in call.keywords:
        args[kw.arg] = kw.value
    args = {p: args.get(p, defaults.get(p)) for p in params}
    if any(v is None for v in args.values()) or len(call.args) > len(params) or \
            any(isinstance(a, ast.Starred) for a in call.args):
        raise SpecializeError(f"the call of {fn.__name__} does not match its parameters")
    return body, ret, args


def _assign_results(target: ast.expr | None, ret: ast.expr | None, fn: Callable) -> list[tuple[ast.expr, ast.expr]]:
    """(target, value) pairs of ``target = ret``, leaf by leaf (none for a call as a statement)."""
    if target is None:
        return []
    if ret is None:
        raise SpecializeError(f"{fn.__name__}() returns nothing")
    targets, results = _leaves(target), _leaves(ret)
    if len(results) != len(targets) or (isinstance(target, ast.Tuple) and _shape(target) != _shape(ret)):
        raise SpecializeError(f"{fn.__name__} returns {len(results)} values, {len(targets)} assigned")
    return list(zip(targets, results))


def _inline_shared(call_stmt: ast.stmt, fn: Callable) -> list[ast.stmt]:
    """Rule 2 as C's function-level locals have it (:mod:`.flatten`): the callee's locals are the
    caller's names, its parameters replaced by the arguments themselves (names, literals or
    array elements, so nothing is evaluated twice); refused where that would differ from the call
    (the callee assigns a parameter or an element passed); a local of the callee that an argument
    reads is renamed."""
    target = call_stmt.targets[0] if isinstance(call_stmt, ast.Assign) else None
    body, ret, args = _callee(call_stmt, fn, target is not None)
    where = f"{fn.__name__}() (line {call_stmt.lineno})"
    pure = (ast.Name, ast.Constant, ast.Subscript, ast.BinOp, ast.UnaryOp, ast.Tuple, ast.Slice, ast.Load,
            ast.operator, ast.unaryop, ast.Call)  # calls: of index functions (ip(0, j)) and math
    stores = set(_stores(ast.Module(body=body, type_ignores=[])))
    for p, a in args.items():
        # a name, a literal, an element, or arithmetic on those (a loop's index, 2 + a, ip(0, j)): pure,
        # so it gives the same value wherever the parameter is read
        if not all(isinstance(n, pure) for n in ast.walk(a)):
            raise SpecializeError(f"{where}: the argument {ast.unparse(a)!r}: give a name, a constant or an element")
    for n in sorted(stores & set(args)):
        raise SpecializeError(f"{where} assigns {n!r}, its parameter")
    # a local of the callee that an argument reads (the caller's a in 2 + a) gets a name of its own
    read = {n.id for a in args.values() for n in ast.walk(a) if isinstance(n, ast.Name)}
    own = {n: ast.Name(f"{n}_{fn.__name__}", ast.Load()) for n in stores & read}
    holder = _Rename(own).visit(ast.Module(body=body + [ast.Expr(ret if ret is not None else ast.Constant(None))],
                                           type_ignores=[]))
    holder = _Substitute(args).visit(holder)
    # an element is read where the parameter is: the callee must not write it (the same text; the
    # slots of one buffer passed under several names are told apart by their constant indices)
    written = {ast.unparse(n) for n in ast.walk(holder) if isinstance(n, ast.Subscript) and isinstance(n.ctx, ast.Store)}
    for a in args.values():
        if isinstance(a, ast.Subscript) and ast.unparse(a) in written:
            raise SpecializeError(f"{where}: the argument {ast.unparse(a)!r} is an element it writes")
    out = holder.body[:-1]
    pairs = [(t, v) for t, v in _assign_results(target, holder.body[-1].value, fn)
             if not (isinstance(t, ast.Name) and isinstance(v, ast.Name) and t.id == v.id)]
    if len(pairs) == 1:
        out.append(ast.Assign([pairs[0][0]], pairs[0][1]))
    elif pairs:  # at once, as the call assigns them
        out.append(ast.Assign([ast.Tuple([t for t, _ in pairs], ast.Store())], ast.Tuple([v for _, v in pairs], ast.Load())))
    return out or [ast.Pass()]


class _Substitute(ast.NodeTransformer):
    """Names read -> (copies of) expressions."""

    def __init__(self, env: dict[str, ast.expr]):
        self.env = env

    def visit_Name(self, node):
        if isinstance(node.ctx, ast.Load) and node.id in self.env:
            return ast.copy_location(copy.deepcopy(self.env[node.id]), node)
        return node


def _inline(call_stmt: ast.Assign, fn: Callable, caller_names: set[str]) -> list[ast.stmt]:
    """The statements that replace ``targets = fn(args)`` inside a function of ``caller_names``."""
    target = call_stmt.targets[0]
    targets = [t.id for t in _leaves(target)]
    body, ret, args = _callee(call_stmt, fn, True)
    _assign_results(target, ret, fn)  # checks the shape
    params = list(args)
    body = body + [ast.Return(ret)]

    # the literal arguments first (flags), and the branches they decide folded: what is left assigns
    consts = {p: a for p, a in args.items() if isinstance(a, ast.Constant)}
    never_assigned = set(params) - set(_stores(ast.Module(body=body[:-1], type_ignores=[])))
    signature = ast.arguments(posonlyargs=[], args=[ast.arg(p) for p in params], kwonlyargs=[], kw_defaults=[],
                              defaults=[])
    holder = ast.FunctionDef(name="_", args=signature, body=body, decorator_list=[], returns=None, type_comment=None)
    _Rename({p: a for p, a in consts.items() if p in never_assigned}).visit(holder)
    _fold(holder)
    body = holder.body
    results = _leaves(body[-1].value)
    assigned = set(_stores(ast.Module(body=body[:-1], type_ignores=[])))
    result_of = {t: r for t, r in zip(targets, results)}
    arg_names = [a.id for a in args.values() if isinstance(a, ast.Name)]
    rename: dict[str, ast.expr] = {}
    prelude: list[ast.stmt] = []
    for p, a in args.items():
        if isinstance(a, ast.Constant) and p not in assigned:
            rename[p] = a
        elif isinstance(a, ast.Name) and (p not in assigned or (
                isinstance(result_of.get(a.id), ast.Name) and result_of[a.id].id == p and arg_names.count(a.id) == 1)):
            rename[p] = a  # read only, or written where the caller takes it back as this result
        else:
            tmp = f"{p}_{fn.__name__}"
            prelude.append(ast.Assign([ast.Name(tmp, ast.Store())], a))
            rename[p] = ast.Name(tmp, ast.Load())
    for local in assigned - set(params):
        result = result_of.get(local)
        if local in caller_names and not (isinstance(result, ast.Name) and result.id == local):
            rename[local] = ast.Name(f"{local}_{fn.__name__}", ast.Load())
    # a read-only parameter whose caller name the body writes (through another name) reads it before
    written = {rename[n].id if isinstance(rename.get(n), ast.Name) else n for n in assigned}
    for p, a in args.items():
        if p not in assigned and isinstance(a, ast.Name) and a.id in written:
            tmp = f"{p}_{fn.__name__}"
            prelude.append(ast.Assign([ast.Name(tmp, ast.Store())], a))
            rename[p] = ast.Name(tmp, ast.Load())
    renamer = _Rename(rename)
    out = prelude + [renamer.visit(s) for s in body[:-1]]
    pairs = [(t, renamer.visit(r)) for t, r in zip(targets, results)]
    pairs = [(t, r) for t, r in pairs if not (isinstance(r, ast.Name) and r.id == t)]
    if pairs:
        out.append(ast.Assign([ast.Tuple([ast.Name(t, ast.Store()) for t, _ in pairs], ast.Store())],
                              ast.Tuple([r for _, r in pairs], ast.Load())))
    return out or [ast.Pass()]


class _Inliner(ast.NodeTransformer):
    """Rule 2 on every statement that calls one of ``functions``, and again on what it put in
    their place (a step calling a step); ``shared``: with C's locals (:func:`_inline_shared`)."""

    def __init__(self, functions: dict[str, Callable], shared: bool = False):
        self.functions = functions
        self.shared = shared
        self.names: list[set[str]] = []

    def visit_FunctionDef(self, node):
        self.names.append({n.id for n in ast.walk(node) if isinstance(n, ast.Name)})
        self.generic_visit(node)
        self.names.pop()
        return node

    def _called(self, node) -> Callable | None:
        call = node.value
        if isinstance(call, ast.Call) and isinstance(call.func, ast.Name) and call.func.id in self.functions:
            return self.functions[call.func.id]
        return None

    def _replace(self, node, fn):
        if isinstance(node, ast.Assign) and len(node.targets) != 1:
            raise SpecializeError(f"line {node.lineno}: assign {fn.__name__}(...) once")
        if self.shared:
            out = _inline_shared(node, fn)
        else:
            t = node.targets
            if len(t) != 1 or not all(isinstance(e, ast.Name) for e in _leaves(t[0])):
                raise SpecializeError(f"line {node.lineno}: assign {fn.__name__}(...) to names")
            out = _inline(node, fn, self.names[-1])
        out[0].notes = getattr(node, "notes", []) + getattr(out[0], "notes", [])  # the call's comments
        # what the callee's body calls, inlined too (its names are the caller's now)
        self.names[-1] |= {n.id for s in out for n in ast.walk(s) if isinstance(n, ast.Name)}
        done = []
        for s in out:
            r = self.visit(s)
            done.extend(r if isinstance(r, list) else [r])
        return done

    def visit_Assign(self, node):
        fn = self._called(node)
        if fn is not None:
            return self._replace(node, fn)
        return node

    def visit_Expr(self, node):
        fn = self._called(node)
        if fn is not None and self.shared:
            return self._replace(node, fn)
        return node


def _is_float_one(e: ast.expr) -> bool:
    return isinstance(e, ast.Constant) and type(e.value) is float and e.value == 1.0


class _Fold(ast.NodeTransformer):
    """One pass of folding on literals; ``changed`` says whether it did anything."""

    changed = False

    def visit_If(self, node):
        node.test = self.visit(node.test)
        if not isinstance(node.test, ast.Constant):
            return self.generic_visit(node)
        self.changed = True
        out = []
        for s in node.body if node.test.value else node.orelse:
            r = self.visit(s)
            out.extend(r if isinstance(r, list) else [] if r is None else [r])
        return out  # the branch taken, in place of the if

    def visit_IfExp(self, node):
        node = self.generic_visit(node)
        if isinstance(node.test, ast.Constant):
            self.changed = True
            return node.body if node.test.value else node.orelse
        return node

    def visit_UnaryOp(self, node):
        node = self.generic_visit(node)
        if isinstance(node.op, ast.Not) and isinstance(node.operand, ast.Constant):
            self.changed = True
            return ast.copy_location(ast.Constant(not node.operand.value), node)
        return node

    def visit_BoolOp(self, node):
        node = self.generic_visit(node)
        is_and = isinstance(node.op, ast.And)
        values = []
        for k, v in enumerate(node.values):
            if isinstance(v, ast.Constant):
                if bool(v.value) != is_and:  # False in an and, True in an or: the rest is never evaluated
                    self.changed |= k < len(node.values) - 1
                    if not values:
                        self.changed = True
                        return ast.copy_location(ast.Constant(v.value), node)
                    values.append(v)
                    break
                if k < len(node.values) - 1:  # True in an and, False in an or, not last: its value is never the result
                    self.changed = True
                    continue
            values.append(v)
        if len(values) == 1:
            return values[0]
        node.values = values
        return node

    def visit_Compare(self, node):
        node = self.generic_visit(node)
        operands = [node.left] + node.comparators
        if len(node.ops) == 1 and all(isinstance(e, ast.Constant) for e in operands) \
                and type(node.ops[0]) in _FOLD_CMPOPS:
            self.changed = True
            return ast.copy_location(ast.Constant(_FOLD_CMPOPS[type(node.ops[0])](node.left.value,
                                                                                  node.comparators[0].value)), node)
        return node

    def visit_BinOp(self, node):
        node = self.generic_visit(node)
        op = _FOLD_BINOPS.get(type(node.op))
        if op is None:
            return node
        if isinstance(node.left, ast.Constant) and isinstance(node.right, ast.Constant):
            try:
                value = op(node.left.value, node.right.value)
            except (ArithmeticError, TypeError):
                return node
            self.changed = True
            return ast.copy_location(ast.Constant(value), node)
        if isinstance(node.op, ast.Mult) and (_is_float_one(node.left) or _is_float_one(node.right)):
            self.changed = True
            return node.right if _is_float_one(node.left) else node.left
        return node


def _assigns_literal(s: ast.stmt) -> bool:
    return isinstance(s, ast.Assign) and len(s.targets) == 1 and isinstance(s.targets[0], ast.Name) \
        and isinstance(s.value, ast.Constant)


def _propagate(fdef: ast.FunctionDef) -> bool:
    """Replace the locals of ``fdef`` (and of the functions in it) that are assigned a literal once,
    at the top of a body, by it; True if any was."""
    changed = False
    for node in [n for n in ast.walk(fdef) if isinstance(n, ast.FunctionDef)]:
        declared = {name for n in ast.walk(fdef) if isinstance(n, (ast.Nonlocal, ast.Global)) for name in n.names}
        params = {a.arg for a in node.args.args}
        counts: dict[str, int] = {}
        for name in _stores(node):
            counts[name] = counts.get(name, 0) + 1
        for s, after in zip(list(node.body), list(node.body[1:])):
            # x = literal overwritten by the next statement, which does not read x: a dead store
            if _assigns_literal(s) and isinstance(after, ast.Assign) and len(after.targets) == 1 \
                    and isinstance(after.targets[0], ast.Name) and after.targets[0].id == s.targets[0].id \
                    and s.targets[0].id not in {n.id for n in ast.walk(after.value) if isinstance(n, ast.Name)}:
                node.body.remove(s)
                counts[s.targets[0].id] -= 1
                changed = True
        for k, s in enumerate(list(node.body)):
            # x = y, where nothing assigns y after it: x is y (a copy such as g = gyro)
            if isinstance(s, ast.Assign) and len(s.targets) == 1 and isinstance(s.targets[0], ast.Name) \
                    and isinstance(s.value, ast.Name) and s in node.body:
                x, y = s.targets[0].id, s.value.id
                k = node.body.index(s)
                later = [n for t in node.body[k + 1:] for n in _stores(t)]
                if counts.get(x) == 1 and x not in declared | params and y not in declared and y not in later \
                        and not any(isinstance(n, ast.FunctionDef) for t in node.body[k + 1:] for n in ast.walk(t)):
                    node.body.remove(s)
                    _Rename({x: ast.Name(y, ast.Load())}).visit(node)
                    changed = True
        for s in list(node.body):
            if isinstance(s, ast.Assign) and len(s.targets) == 1 and isinstance(s.targets[0], ast.Name) \
                    and isinstance(s.value, ast.Constant):
                name = s.targets[0].id
                if counts.get(name) == 1 and name not in declared and name not in params:
                    node.body.remove(s)
                    _Rename({name: s.value}).visit(node)
                    changed = True
    return changed


def _fold(fdef: ast.FunctionDef) -> None:
    """Fold ``fdef`` in place until nothing changes."""
    while True:
        fold = _Fold()
        fold.visit(fdef)
        if not (fold.changed | _propagate(fdef)):
            return


def _drop_parameters(args: ast.arguments, names: set[str]) -> None:
    """Remove the parameters ``names`` from ``args``, each kept one with its own default (Python
    lines the defaults up with the last positional parameters, so a dropped one shifts them)."""
    positional = args.posonlyargs + args.args
    default_of = dict(zip([a.arg for a in positional[len(positional) - len(args.defaults):]], args.defaults))
    args.posonlyargs = [a for a in args.posonlyargs if a.arg not in names]
    args.args = [a for a in args.args if a.arg not in names]
    # a parameter after a defaulted one has a default too, so the kept defaults stay at the end
    args.defaults = [default_of[a.arg] for a in args.posonlyargs + args.args if a.arg in default_of]
    kept = [(a, d) for a, d in zip(args.kwonlyargs, args.kw_defaults) if a.arg not in names]
    args.kwonlyargs, args.kw_defaults = [a for a, _ in kept], [d for _, d in kept]


def rewritten(fn: Callable, constants: dict[str, Any] | None = None, inline: dict[str, Callable] | None = None,
              c_locals: bool = False) -> ast.FunctionDef:
    """``fn``'s definition with ``constants`` folded and the calls of ``inline`` inlined (rules
    1-3); ``c_locals``: the callees' locals are the caller's names, as in C (:mod:`.flatten`)."""
    constants = dict(constants or {})
    fdef = _function_def(fn)
    _drop_parameters(fdef.args, set(constants))
    fdef = _Rename({k: ast.Constant(v) for k, v in constants.items()}).visit(fdef)
    _fold(fdef)
    fdef = _Inliner(dict(inline or {}), c_locals).visit(fdef)
    _fold(fdef)
    for node in ast.walk(fdef):  # a body that folded away
        if isinstance(getattr(node, "body", None), list) and not node.body:
            node.body = [ast.Pass()]
    return ast.fix_missing_locations(fdef)


def _emit(stmts: list[ast.stmt], depth: int, out: list[str]) -> None:
    """``stmts`` as source lines, each after its comments (``notes``)."""
    pad = "    " * depth
    for s in stmts:
        out.extend(f"{pad}# {n}" for n in getattr(s, "notes", ()))
        if isinstance(s, ast.If):
            _emit_if(s, depth, out)
        elif isinstance(s, (ast.FunctionDef, ast.For, ast.While)) and not getattr(s, "orelse", None):
            head = copy.copy(s)
            head.body = [ast.Pass()]
            head = ast.unparse(head)
            out.extend(pad + line for line in head.splitlines()[:-1])
            _emit(s.body, depth + 1, out)
        else:
            out.extend(pad + line for line in ast.unparse(s).splitlines())


def _emit_if(s: ast.If, depth: int, out: list[str], keyword: str = "if") -> None:
    pad = "    " * depth
    note = "; ".join(getattr(s, "notes", ())) if keyword == "elif" else ""
    out.append(f"{pad}{keyword} {ast.unparse(s.test)}:" + (f"  # {note}" if note else ""))
    _emit(s.body, depth + 1, out)
    if len(s.orelse) == 1 and isinstance(s.orelse[0], ast.If):
        _emit_if(s.orelse[0], depth, out, "elif")
    elif s.orelse:
        note = getattr(s, "else_note", None)
        out.append(f"{pad}else:" + (f"  # {note}" if note else ""))
        _emit(s.orelse, depth + 1, out)


def _source(fdef: ast.FunctionDef) -> str:
    out: list[str] = []
    _emit([fdef], 0, out)
    return "\n".join(out) + "\n"


def _globals(fn: Callable, inline: dict[str, Callable], namespace: dict[str, Any] | None) -> dict[str, Any]:
    env: dict[str, Any] = {}
    for f in inline.values():
        env.update(f.__globals__)
    env.update(fn.__globals__)
    env.update(namespace or {})
    return env


def specialize(factory: Callable, constants: dict[str, Any] | None = None,
               inline: dict[str, Callable] | None = None, namespace: dict[str, Any] | None = None) -> Callable:
    """A copy of ``factory`` with ``constants`` (name -> literal) folded and the calls of ``inline``
    (name -> function) replaced by their bodies (see the module doc). ``namespace``: extra globals of
    the copy (the factory's and the inlined functions' globals are there). The copy's source is in its
    ``source`` attribute and in tracebacks."""
    constants = dict(constants or {})
    inline = dict(inline or {})
    src = _source(rewritten(factory, constants, inline))
    flags = ", ".join(f"{k}={v!r}" for k, v in constants.items() if isinstance(v, bool))
    filename = f"<specialized {factory.__module__}.{factory.__qualname__}({flags}) #{next(_serial)}>"
    linecache.cache[filename] = (len(src), None, src.splitlines(True), filename)
    env = _globals(factory, inline, namespace)
    exec(compile(src, filename, "exec"), env)
    out = env[factory.__name__]
    out.__module__ = factory.__module__
    out.__qualname__ = factory.__qualname__
    out.source = src
    return out


def compile_for_numba(fn: Callable, constants: dict[str, Any] | None = None,
                      inline: dict[str, Callable] | None = None, depends: tuple[Callable, ...] = ()) -> Callable:
    """:func:`specialize`'s copy of ``fn`` as numba's disk cache can keep it (:func:`exec_named`,
    under ``fn``'s file name), the hash taken of the rewritten code and of the source of
    ``depends`` (the functions it calls through globals, compiled by numba apart, e.g. a loop's
    step: numba's cache entry of a caller holds its callees' code but is keyed by the caller's file
    alone), so a change in another file is compiled afresh instead of loading a stale entry."""
    inline = dict(inline or {})
    src = _source(rewritten(fn, dict(constants or {}), inline))
    key = "".join(getattr(f, "source", None) or inspect.getsource(f) for f in depends)
    return exec_named(src, fn.__name__, inspect.getfile(fn), _globals(fn, inline, None), key)


def exec_named(src: str, name: str, filename: str, env: dict[str, Any], key: str = "") -> Callable:
    """The function ``name`` that ``src`` defines, renamed ``name_<hash of src and key>`` and run
    among the globals ``env`` compiled under ``filename``: numba's disk cache locates an entry by
    the file (and drops it when that file changes) and the function's name, so new code is a new
    name, never a stale kernel, and the same code the same name in every process: the cache hits.
    The source made is in its ``source`` attribute."""
    new = f"{name}_{hashlib.sha1((src + key).encode()).hexdigest()[:10]}"
    src = src.replace(f"def {name}(", f"def {new}(", 1)
    exec(compile(src, filename, "exec"), env)
    out = env[new]
    out.source = src
    return out


def inline_body(fn: Callable, constants: dict[str, Any] | None = None,
                inline: dict[str, Callable] | None = None) -> str:
    """The statements of the plain function ``fn`` as source text, for the C translator
    (:func:`tiltfusion.export.codegen.to_c`): ``constants`` folded, the calls of ``inline``
    inlined, without its docstring and its final ``return`` (the caller maps the returned names
    to C outputs), its comments kept. Its parameters are the caller's externals."""
    fdef = rewritten(fn, dict(constants or {}), dict(inline or {}))
    body = fdef.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
            and isinstance(body[0].value.value, str):
        body = body[1:]
    if body and isinstance(body[-1], ast.Return):
        body = body[:-1]
    if all(isinstance(x, ast.Pass) for x in body):
        raise SpecializeError(f"{fn.__name__} has no statements to translate")
    out: list[str] = []
    _emit(body, 0, out)
    return "\n".join(out) + "\n"
