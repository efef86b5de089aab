"""Python scalar arithmetic (the source a numba kernel is compiled from) as C99 float32.

A filter's step is written once in Python, compiled by numba for batch runs and run as a
closure for streaming: a real function (the single-axis ``estimators.kalman_equations.kalman_step``,
given as ``inspect.getsource``; its constant flags folded by ``constants``) or source text
(the matched and model-aided steps' bodies, with their calls inlined by
:func:`tiltfusion.estimators.rewrite.inline_body`; the 3-D tilt filter's ``estimators.tilt3d_step.c_step``,
flattened to straight-line code by :mod:`tiltfusion.estimators.flatten`: ``export.c.tilt3d_step_source``). :func:`to_c` translates it into the body of
a C function, so the exported C filter is that core too, not a port written beside it. The text uses a small
subset of Python, and anything outside it is refused (a :class:`ParameterError` naming the
line) rather than guessed at:

    statements    ``a = expr``, ``a = b = expr``, ``a, b = x, y``, ``if``/``elif``/``else``
    expressions   float and bool constants, names, + - * / and unary -, comparisons
                  (one operator each), ``and``/``or``/``not``, ``x if c else y``, calls of
                  the functions given in ``functions`` (sqrt -> sqrtf, ...)

Every name is a C ``float`` but those whose every assignment is a truth value (a
comparison, and/or/not, True/False), which are ``int``. The order of evaluation is the
Python text's: the C is fully parenthesised after the Python parse tree, so a C compiler
(without -ffast-math) computes the same operations in the same order, in float32.
Assignments to names that are never read (and are not state or outputs) are dropped, so
gcc's -Wall -Wextra -Werror has nothing to say; the comments of the text are kept.

Names given as ``wide`` are two floats (hi + lo, about 48 bits) in C: an assignment to
one is computed in two-float arithmetic where that matters (:meth:`_Translator.wpart`),
so state that takes a small increment every step does not collect float32 rounding
errors. That is the one place the C does more than the text: the same operations, some
of them with their rounding error kept (docs/export-c.md).
"""

from __future__ import annotations

import ast
import math
import textwrap
from dataclasses import dataclass, field

from tiltfusion.errors import ParameterError
from tiltfusion.estimators.rewrite import source_comments

__all__ = ["CCode", "to_c", "c_float", "c_value", "c_doc_comment"]

_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}
_CMPOPS = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!="}


#: the largest and the smallest normal float32
FLT_MAX = 3.4028234663852886e38
FLT_MIN = 1.1754943508222875e-38


def c_float(x: float) -> str:
    """A float32 C literal of ``x`` (the compiler rounds the shortest exact decimal of the double);
    refused, naming the value, if float32 cannot hold it. The one literal writer of the C export."""
    x = float(x)
    if not math.isfinite(x):
        raise ParameterError(f"cannot export the non-finite value {x!r} to C")
    if abs(x) > FLT_MAX:  # the literal would be inf in float32
        raise ParameterError(f"cannot export {x!r} to C: a float32 holds at most {FLT_MAX:.8g}")
    if x != 0.0 and abs(x) < FLT_MIN:  # subnormal or 0 in float32: the value would be lost
        raise ParameterError(f"cannot export {x!r} to C: a float32 holds no normal number below {FLT_MIN:.8g} "
                             f"(give 0 or a larger value)")
    text = repr(x)
    if "e" not in text and "." not in text:
        text += ".0"
    return text + "f"


def c_value(x) -> str:
    """A parameter as C: 0/1 for a flag, (-)INFINITY for an infinite value (a part turned
    off), else :func:`c_float`."""
    if isinstance(x, bool):
        return "1" if x else "0"
    x = float(x)
    if math.isinf(x):
        return "INFINITY" if x > 0 else "-INFINITY"
    return c_float(x)


def c_doc_comment(cls, note: str = "") -> str:
    """The C block comment above an exported header's parameter macros: what they are
    (``note`` added), then the field descriptions of the parameter dataclass ``cls``'s
    docstring (all but its first paragraph): the header documents its macros from the one
    description there is."""
    import inspect

    fields = inspect.cleandoc(cls.__doc__).split("\n\n", 1)[1]
    name = cls.__name__
    head = (f"The tuned values: fields of tiltfusion's {name}, same names upper-cased, same units (inf is "
            f"INFINITY here).{' ' + note if note else ''} What each means ({name}'s own documentation):")
    lines = textwrap.wrap(head, 92) + [""] + fields.splitlines()
    return "/* " + "\n".join(f" * {line}".rstrip() for line in lines).replace("*/", "* /")[3:] + "\n */"


@dataclass
class CCode:
    """The translation: the statements, and the locals they need (declared by the caller)."""

    body: str
    floats: list[str] = field(default_factory=list)
    ints: list[str] = field(default_factory=list)
    wides: list[str] = field(default_factory=list)
    wide_type: str = ""
    float_type: str = "float"

    def declarations(self, indent: str = "    ") -> str:
        """The locals' declarations, initialised to 0 (gcc cannot always see that every
        path assigns before use; the compiler drops the dead stores)."""
        out = []
        for kind, names in ((self.float_type, self.floats), ("int", self.ints), (self.wide_type, self.wides)):
            zero = "0" if kind == "int" else "0.0f" if kind == self.float_type else "{0.0f, 0.0f}"
            per = 8 if kind in (self.float_type, "int") else 5
            for k in range(0, len(names), per):
                out.append(indent + kind + " " + ", ".join(f"{n} = {zero}" for n in names[k:k + per]) + ";")
        return "\n".join(out)

    def update_body(self, load: str, store: str, origin: str, dt_check: bool) -> str:
        """The body of the exported update function around this step, the same for each filter:
        ``load`` (the state and constants into locals, as the step names them), the step's own
        locals, the step (generated from ``origin``) and ``store`` (the state back). ``dt_check``:
        the update returns -1, the state untouched, when dt is not > 0 after the first sample
        (the step's ``ready`` set), as the Python filter refuses it."""
        check = "    if (ready != 0.0f && !(dt > 0.0f))\n        return -1;\n" if dt_check else ""
        return (f"{load}\n{self.declarations()}\n{check}\n"
                f"    /* ---- the step (generated from {origin}) ---- */\n{self.body}\n"
                f"    /* ---- end of the step ---- */\n\n{store}")


def _comments(src: str) -> tuple[dict[int, str], set[int]]:
    """The comments by line (safe inside a C comment), and the lines that hold a comment only."""
    out, whole = source_comments(src)
    return {k: v.replace("*/", "* /") for k, v in out.items()}, whole


class _Translator:
    def __init__(self, src: str, names: dict[str, str], functions: dict[str, str], keep: set[str],
                 bool_names: set[str], wide: set[str], wide_prefix: str, constants: dict | None = None):
        self.src = src
        self.constants = dict(constants or {})  # flags decided here: their if/else folds to one branch
        self.wide = wide            # names kept as two floats (hi + lo)
        self.w = wide_prefix        # the C helpers of the two-float arithmetic: {w}add, ...
        self.names = names          # Python name -> C expression (constants, macros)
        self.functions = functions  # Python function -> C function
        self.keep = keep            # names whose final values are used outside the code
        self.comments, self.comment_lines = _comments(src)
        self.bools = set(bool_names)
        self.assigned: dict[str, None] = {}
        self.loaded: set[str] = set()

    def fail(self, node: ast.AST, what: str):
        line = self.src.splitlines()[node.lineno - 1].strip() if hasattr(node, "lineno") else ""
        raise ParameterError(f"cannot translate to C (line {getattr(node, 'lineno', '?')}: {line!r}): {what}")

    # -- analysis: which names are bools, which are read
    def _is_bool_expr(self, e: ast.expr) -> bool:
        if isinstance(e, (ast.Compare, ast.BoolOp)) or (isinstance(e, ast.UnaryOp) and isinstance(e.op, ast.Not)):
            return True
        if isinstance(e, ast.Constant):
            return isinstance(e.value, bool)
        if isinstance(e, ast.Name):
            return e.id in self.bools
        return False

    def analyse(self, tree: ast.Module) -> None:
        for node in ast.walk(tree):
            if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Load):
                self.loaded.add(node.id)
        changed = True
        while changed:  # a name is a bool when every value assigned to it is
            changed = False
            kinds: dict[str, set[bool]] = {}
            for node in ast.walk(tree):
                if isinstance(node, ast.Assign):
                    for target, value in self._pairs(node):
                        kinds.setdefault(target, set()).add(self._is_bool_expr(value))
            for name, k in kinds.items():
                if k == {True} and name not in self.bools:
                    self.bools.add(name)
                    changed = True
                elif True in k and False in k:
                    self.fail(tree, f"'{name}' is assigned both numbers and truth values")

    def _pairs(self, node: ast.Assign):
        """(target name, value) of an assignment, checking its form."""
        out = []
        for target in node.targets:
            if isinstance(target, ast.Name):
                out.append((target.id, node.value))
            elif isinstance(target, ast.Tuple) and isinstance(node.value, ast.Tuple) \
                    and len(target.elts) == len(node.value.elts) and all(isinstance(t, ast.Name) for t in target.elts):
                if len(node.targets) != 1:
                    self.fail(node, "a chained tuple assignment")
                out.extend((t.id, v) for t, v in zip(target.elts, node.value.elts))
            else:
                self.fail(node, "only names and tuples of names can be assigned")
        return out

    # -- expressions
    def expr(self, e: ast.expr) -> str:
        if isinstance(e, ast.Constant):
            if isinstance(e.value, bool):
                return "1" if e.value else "0"
            if isinstance(e.value, (int, float)):
                return c_float(e.value)
            self.fail(e, f"the constant {e.value!r}")
        if isinstance(e, ast.Name) and e.id in self.constants:
            return self.expr(ast.Constant(self.constants[e.id]))
        if isinstance(e, ast.Name):
            return f"{e.id}.hi" if e.id in self.wide else self.names.get(e.id, e.id)
        if isinstance(e, ast.BinOp) and type(e.op) in _BINOPS:
            return f"({self.expr(e.left)} {_BINOPS[type(e.op)]} {self.expr(e.right)})"
        if isinstance(e, ast.UnaryOp) and isinstance(e.op, ast.USub):
            return f"(-{self.expr(e.operand)})"
        if isinstance(e, ast.UnaryOp) and isinstance(e.op, ast.Not):
            return f"(!{self.expr(e.operand)})"
        if isinstance(e, ast.Compare):
            if len(e.ops) != 1 or type(e.ops[0]) not in _CMPOPS:
                self.fail(e, "a chained or unsupported comparison")
            return f"({self.expr(e.left)} {_CMPOPS[type(e.ops[0])]} {self.expr(e.comparators[0])})"
        if isinstance(e, ast.BoolOp):
            op = " && " if isinstance(e.op, ast.And) else " || "
            return "(" + op.join(self.expr(v) for v in e.values) + ")"
        if isinstance(e, ast.IfExp):
            if self.decided(e.test) is not None:
                return self.expr(e.body if self.decided(e.test) else e.orelse)
            return f"({self.expr(e.test)} ? {self.expr(e.body)} : {self.expr(e.orelse)})"
        if isinstance(e, ast.Call) and isinstance(e.func, ast.Name) and e.func.id in self.functions \
                and not e.keywords:
            return f"{self.functions[e.func.id]}(" + ", ".join(self.expr(a) for a in e.args) + ")"
        self.fail(e, f"the expression {ast.unparse(e)!r}")

    def has_wide(self, e: ast.expr) -> bool:
        return any(isinstance(n, ast.Name) and n.id in self.wide for n in ast.walk(e))

    def wexpr(self, e: ast.expr, top: bool = False) -> str:
        """``e`` in two-float arithmetic, for a two-float target (a C expression of the
        two-float type): see :meth:`wpart`; the outermost sum or difference of plain floats
        is made exact (Knuth's two-sum), as in ``c = 1 - u/2``."""
        w = self.w
        if top and not self.has_wide(e) and isinstance(e, ast.BinOp) and isinstance(e.op, (ast.Add, ast.Sub)):
            fn = "sum" if isinstance(e.op, ast.Add) else "diff"
            return f"{w}{fn}({self._strip(self.expr(e.left))}, {self._strip(self.expr(e.right))})"
        code, wide = self.wpart(e)
        return code if wide else f"{w}of({code})"

    def wpart(self, e: ast.expr) -> tuple[str, bool]:
        """``e`` as a two-float expression (True) or a float one (False): sums, differences
        and products of two-floats are done in two-float arithmetic; a two-float times (or
        over) a plain variable is a small increment wherever the filter has one (q_x e_x,
        s k k), computed in float from the hi part (its relative precision is enough); by
        a power of two both parts are scaled (exact); anything else is float."""
        w = self.w
        if not self.has_wide(e):
            return self._strip(self.expr(e)), False
        if isinstance(e, ast.Name):
            return e.id, True
        if isinstance(e, ast.UnaryOp) and isinstance(e.op, ast.USub):
            code, wide = self.wpart(e.operand)
            return (f"{w}neg({code})", True) if wide else (f"-({code})", False)
        if isinstance(e, ast.BinOp) and type(e.op) in _BINOPS:
            if isinstance(e.op, ast.Mult):
                for wide_side, other in ((e.left, e.right), (e.right, e.left)):
                    if _power_of_two(other):
                        code, wide = self.wpart(wide_side)
                        if wide:
                            return f"{w}scale({code}, {self._strip(self.expr(other))})", True
            left, lw = self.wpart(e.left)
            right, rw = self.wpart(e.right)
            if isinstance(e.op, ast.Add):
                if lw or rw:
                    return (f"{w}add({left}, {right})" if lw and rw else
                            f"{w}addf({left}, {right})" if lw else f"{w}addf({right}, {left})"), True
            elif isinstance(e.op, ast.Sub):
                if lw or rw:
                    return (f"{w}sub({left}, {right})" if lw and rw else
                            f"{w}addf({left}, -({right}))" if lw else f"{w}addf({w}neg({right}), {left})"), True
            elif lw and rw:
                return (f"{w}mul({left}, {right})" if isinstance(e.op, ast.Mult) else f"{w}div({left}, {right})"), True
        return self._strip(self.expr(e)), False  # in float, two-floats read as their hi parts

    def value(self, target: str, e: ast.expr) -> str:
        return self.wexpr(e, top=True) if target in self.wide else self._strip(self.expr(e))

    @staticmethod
    def _strip(text: str) -> str:
        return text[1:-1] if text.startswith("(") and text.endswith(")") and _balanced(text[1:-1]) else text

    def decided(self, test: ast.expr) -> bool | None:
        """The value of a test that is one of the ``constants``, else None."""
        if isinstance(test, ast.Name) and test.id in self.constants:
            return bool(self.constants[test.id])
        return None

    # -- statements
    def stmts(self, body: list[ast.stmt], depth: int) -> list[str]:
        out = []
        for s in body:
            pad = "    " * depth
            if isinstance(s, ast.If) and self.decided(s.test) is not None:
                out.extend(self.stmts(s.body if self.decided(s.test) else s.orelse, depth))
                continue
            note = self.note(s)
            if isinstance(s, ast.Assign):
                lines = self.assign(s)
                if lines and note:
                    out.append(f"{pad}/* {note} */")
                out.extend(pad + line for line in lines)
            elif isinstance(s, ast.If):
                if note:
                    out.append(f"{pad}/* {note} */")
                out.extend(self.if_(s, depth))
            elif isinstance(s, ast.Pass):
                continue
            else:
                self.fail(s, f"the statement {type(s).__name__}")
        return out

    def note(self, s: ast.stmt) -> str | None:
        """The comment lines just above a statement and the comment at its end."""
        lines, k = [], s.lineno - 1
        while k in self.comment_lines:
            lines.insert(0, self.comments[k])
            k -= 1
        if s.lineno in self.comments and s.lineno not in self.comment_lines:
            lines.append(self.comments[s.lineno])
        return "; ".join(lines) or None

    def assign(self, s: ast.Assign) -> list[str]:
        pairs = self._pairs(s)
        live = [(t, v) for t, v in pairs if t in self.loaded or t in self.keep]
        for t, _ in pairs:
            if t in self.names:
                self.fail(s, f"'{t}' is a constant here and cannot be assigned")
        if len(s.targets) == 1 and isinstance(s.targets[0], ast.Tuple):
            # a, b = x, y: Python evaluates the right side first; C assigns in order, which is
            # the same when no value reads a name assigned before it in the tuple
            done: set[str] = set()
            for t, v in pairs:
                reads = {n.id for n in ast.walk(v) if isinstance(n, ast.Name)}
                if reads & done:
                    self.fail(s, "a tuple assignment whose values read its own targets")
                done.add(t)
            for t, _ in live:
                self.assigned[t] = None
            return [f"{t} = {self.value(t, v)};" for t, v in live]
        if not live:
            return []
        for t, _ in live:
            self.assigned[t] = None
        out = []
        for group in ([t for t, _ in live if t not in self.wide], [t for t, _ in live if t in self.wide]):
            if group:
                out.append(" = ".join(group) + f" = {self.value(group[0], s.value)};")
        return out

    def if_(self, s: ast.If, depth: int, prefix: str = "if") -> list[str]:
        pad = "    " * depth
        out = [f"{pad}{prefix} ({self._strip(self.expr(s.test))}) {{"]
        out += self.stmts(s.body, depth + 1)
        if len(s.orelse) == 1 and isinstance(s.orelse[0], ast.If) and self._line(s.orelse[0]).startswith("elif"):
            return out + self.if_(s.orelse[0], depth, "} else if")
        if s.orelse:
            k = s.orelse[0].lineno - 1  # the line of the else
            note = self.comments.get(k) if self._line(s.orelse[0], -1).startswith("else") else None
            out.append(f"{pad}}} else {{" + (f"  /* {note} */" if note else ""))
            out += self.stmts(s.orelse, depth + 1)
        out.append(f"{pad}}}")
        return out

    def _line(self, node: ast.AST, offset: int = 0) -> str:
        return self.src.splitlines()[node.lineno - 1 + offset].strip()


def _power_of_two(e: ast.expr) -> bool:
    if isinstance(e, ast.UnaryOp) and isinstance(e.op, ast.USub):
        return _power_of_two(e.operand)
    if not (isinstance(e, ast.Constant) and isinstance(e.value, (int, float)) and not isinstance(e.value, bool)):
        return False
    m, _ = math.frexp(abs(float(e.value)))
    return m == 0.5


def _balanced(text: str) -> bool:
    depth = 0
    for ch in text:
        depth += ch == "("
        depth -= ch == ")"
        if depth < 0:
            return False
    return depth == 0


def to_c(src: str, *, names: dict[str, str], functions: dict[str, str], keep: set[str] | frozenset[str] = frozenset(),
         bool_names: set[str] | frozenset[str] = frozenset(), external: set[str] | frozenset[str] = frozenset(),
         wide: set[str] | frozenset[str] = frozenset(), wide_type: str = "tf_f2", wide_prefix: str = "tf_f2_",
         depth: int = 1, constants: dict | None = None, float_type: str = "float") -> CCode:
    """Translate ``src`` (Python statements, or one function: ``inspect.getsource`` of a step)
    into C statements.

    A function's body is translated without its docstring; its final ``return a, b, ...`` (names)
    is dropped and those names are kept (they are the outputs the caller stores).

    names:      Python names that are constants, and the C text for each (macros, literals)
    functions:  the callable names and their C functions
    keep:       names whose values are used after the code (state, outputs): never dropped
    bool_names: names known to be truth values that the code reads but does not assign
    external:   names the caller declares (state, inputs, constants): not in the locals
    wide:       names kept as two floats, hi + lo, of the C type ``wide_type`` (a struct of
                floats hi, lo; the caller declares those in ``external`` so): assignments to
                them are computed in two-float arithmetic with the helpers ``wide_prefix`` +
                of, sum, diff, neg, add, addf, sub, mul, div, scale; elsewhere they read as
                their hi part
    depth:      indentation level of the statements
    constants:  flags decided at translation (name -> value): ``if flag:`` and ``x if flag else y``
                keep the branch taken, a read of the name is the literal
    float_type: the C type of the float locals (``float``; a typedef to compile the same code in double)
    """
    tree = ast.parse(src)
    if len(tree.body) == 1 and isinstance(tree.body[0], ast.FunctionDef):
        body = tree.body[0].body
        if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
            body = body[1:]  # the docstring
        if body and isinstance(body[-1], ast.Return):
            ret = body[-1].value
            outs = ret.elts if isinstance(ret, ast.Tuple) else [ret]
            if not all(isinstance(n, ast.Name) for n in outs):
                raise ParameterError(f"cannot translate to C (line {ret.lineno}): return names only")
            keep = set(keep) | {n.id for n in outs}
            body = body[:-1]
        tree = ast.Module(body=body, type_ignores=[])
    tr = _Translator(src, names, functions, set(keep), set(bool_names), set(wide), wide_prefix, constants)
    tr.analyse(tree)
    if tr.bools & tr.wide:
        raise ParameterError(f"truth values cannot be two floats: {sorted(tr.bools & tr.wide)}")
    body = "\n".join(tr.stmts(tree.body, depth))
    local = [n for n in tr.assigned if n not in external]
    return CCode(body, [n for n in local if n not in tr.bools and n not in tr.wide],
                 [n for n in local if n in tr.bools], [n for n in local if n in tr.wide], wide_type, float_type)
