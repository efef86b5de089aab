"""Issue 13's regrouping of the package: OLD module -> NEW module, and an idempotent rewriter of
every import and dotted name that refers to an old module (src/, tests/, benchmarks/, docs/, README).

Run from the repository root after the ``git mv`` of the moves (and again after every merge that
brings code written against the old layout): ``python tools/relayout.py [--move]``.
``--move`` also performs the ``git mv`` of old files still in place (e.g. a module a merge added at
the old path). Not package code.

Rules (idempotent):
* a relative import in a file is resolved against the file's OLD location (where its author wrote
  it); if the target moved, or the file moved so the relative form now points elsewhere, the import
  is written absolute (``from tiltfusion.io.logs import ...``);
* ``from tiltfusion.X import name`` / ``import tiltfusion.X`` / dotted ``tiltfusion.X.attr`` with X
  an old module -> the new module;
* a "collision" (old module X is now a package X holding the old content as X.leaf, e.g. sensors ->
  sensors.models): ``from tiltfusion.X import a, b`` becomes ``from tiltfusion.X.leaf import a, b``
  when X.leaf defines a and b and they are not subpackages' modules.
"""
from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

PKG = "tiltfusion"
MAPPING = {  # old -> new, relative to the package
    "sensors": "sensors.models",
    "profile": "io.profile",
    "presets": "sensors.presets",
    "smoothing": "estimators.rts",
    "calibration": "tuning.calibrate",
    "tuning": "tuning.selftune",
    "expected_error": "tuning.expected_error",
    "matched_fit": "tuning.matched_fit",
    "tune3d": "tuning.tune3d",
    "logio": "io.logs",
    "imu": "io.imu_logs",
    "protocol": "io.protocol",
    "stream": "io.stream",
    "liveview": "io.liveview",
    "outputs": "io.outputs",
    "progress": "io.progress",
    "scenarios": "sim.scenarios",
    "imu_sim": "sim.imu",
    "sim_logs": "sim.heldout",
    "sim_pendulum": "sim.pendulum",
    "fakedevice": "sim.fakedevice",
    "robot": "sim.robot",
    "export_c": "export.c",
    "c_codegen": "export.codegen",
    "estimators.model_aided_c": "export.model_aided",
    "reproduce": "experiments.reproduce",
    "broad": "experiments.broad",
    "plots": "plots.figures",
    "tuning_plots": "plots.tuning",
    "imu_filter": "filtering",
    # batch.py (t11) stays at the top: the per-file filter job sits above io/, tuning/ and filtering
}
DIRS = {"c_templates": "export/templates"}  # resource folders (git mv only)
LITERAL = {  # resource lookups and paths written out (exact text -> new text)
    'resources.files("tiltfusion").joinpath("c_templates"': 'resources.files("tiltfusion.export").joinpath("templates"',
    "``tiltfusion/c_templates``": "``tiltfusion/export/templates``",
    '"liveview/*.html", "c_templates/*.c", "c_templates/*.h", "c_templates/*.ino",\n              "c_templates/*.properties"':
        '"io/liveview/*.html", "export/templates/*.c", "export/templates/*.h",\n              "export/templates/*.ino", "export/templates/*.properties"',
}
FULL = {f"{PKG}.{o}": f"{PKG}.{n}" for o, n in MAPPING.items()}
COLLIDE = {o for o, n in MAPPING.items() if n.startswith(o + ".")}  # old module name == new package
ROOT = Path(__file__).resolve().parent.parent
SRC = ROOT / "src" / PKG


def module_of(path: Path) -> tuple[str, bool]:
    """(dotted module name, is_package) of a file under src/."""
    rel = path.relative_to(ROOT / "src").with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        return ".".join(parts[:-1]), True
    return ".".join(parts), False


def map_name(name: str) -> str:
    """New dotted name of an old (absolute) module or attribute path."""
    for old in sorted(FULL, key=len, reverse=True):
        if name == old or name.startswith(old + "."):
            if old[len(PKG) + 1:] in COLLIDE:
                continue  # handled by the name check
            return FULL[old] + name[len(old):]
    return name


def old_module(cur: str) -> str:
    """Where a file now at module ``cur`` lived before the move."""
    for old, new in sorted(FULL.items(), key=lambda kv: len(kv[1]), reverse=True):
        if cur == new or cur.startswith(new + "."):
            return old + cur[len(new):]
    return cur


def resolve(level: int, module: str | None, here: str, is_pkg: bool) -> str:
    base = here.split(".")
    if not is_pkg:
        base = base[:-1]
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join(base + ([module] if module else []))


def relative(target: str, here: str, is_pkg: bool) -> str:
    """``target`` as a relative module name seen from module ``here``."""
    base = here.split(".") if is_pkg else here.split(".")[:-1]
    tgt = target.split(".")
    n = 0
    while n < len(base) and n < len(tgt) and base[n] == tgt[n]:
        n += 1
    return "." * (len(base) - n + 1) + ".".join(tgt[n:])


_DEFS: dict[str, set[str]] = {}


def defined_names(mod: str) -> set[str]:
    """Top-level names bound by module ``mod`` (a file under src/)."""
    if mod not in _DEFS:
        p = ROOT / "src" / Path(*mod.split("."))
        f = p / "__init__.py" if p.is_dir() else p.with_suffix(".py")
        names: set[str] = set()
        if f.exists():
            for node in ast.parse(f.read_text()).body:
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    names.add(node.name)
                elif isinstance(node, (ast.Assign, ast.AnnAssign)):
                    for t in (node.targets if isinstance(node, ast.Assign) else [node.target]):
                        names |= {n.id for n in ast.walk(t) if isinstance(n, ast.Name)}
                elif isinstance(node, (ast.Import, ast.ImportFrom)):
                    names |= {(a.asname or a.name).split(".")[0] for a in node.names}
        _DEFS[mod] = names
    return _DEFS[mod]


def is_module(mod: str) -> bool:
    p = ROOT / "src" / Path(*mod.split("."))
    return p.with_suffix(".py").exists() or (p / "__init__.py").exists()


def target_for_names(absmod: str, names: list[str]) -> str:
    """The new module for ``from absmod import names``."""
    new = map_name(absmod)
    short = absmod[len(PKG) + 1:] if absmod.startswith(PKG + ".") else None
    if short in COLLIDE and new == absmod:
        leaf = FULL[absmod]
        sub = [n for n in names if is_module(f"{absmod}.{n}")]
        if not sub and all(n in defined_names(leaf) for n in names):
            return leaf
    return new


def rewrite_python(text: str, path: Path | None) -> str:
    """Rewrite import statements (by line ranges from the ast) of one Python file."""
    try:
        tree = ast.parse(text)
    except SyntaxError:
        return text
    here = is_pkg = here_old = None
    if path is not None and SRC in path.parents:
        here, is_pkg = module_of(path)
        here_old = old_module(here)
    lines = text.splitlines(keepends=True)
    edits = []  # (start, end, new_text)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            absmod = node.module or ""
            if node.level:
                if here is None:
                    continue
                absmod = resolve(node.level, node.module, here_old, is_pkg)
                cur = resolve(node.level, node.module, here, is_pkg)
            else:
                if not absmod.startswith(PKG):
                    continue
                cur = absmod
            names = [a.name for a in node.names]
            # from PKG.x import module -> split the modules that moved
            pieces = []
            keep = []
            for a in node.names:
                sub = f"{absmod}.{a.name}"
                if sub in FULL:
                    newsub = FULL[sub]
                    parent, leaf = newsub.rsplit(".", 1)
                    local = a.asname or a.name
                    pieces.append(f"from {parent} import {leaf}" + (f" as {local}" if local != leaf else ""))
                else:
                    keep.append(a)
            if not pieces:
                new = target_for_names(absmod, names)
                if new == cur:
                    continue  # unchanged (a relative import that still points at the same module)
                if new == absmod and node.level == 0:
                    continue
            else:
                new = target_for_names(absmod, [a.name for a in keep]) if keep else None
            ind = re.match(r"\s*", lines[node.lineno - 1]).group(0)
            out = []
            if keep:
                alias = ", ".join(a.name + (f" as {a.asname}" if a.asname else "") for a in keep)
                if node.level and new == cur:
                    out.append(f"from {'.' * node.level}{node.module or ''} import {alias}")
                elif node.level and here == here_old:  # the file did not move: stay relative
                    out.append(f"from {relative(new, here, is_pkg)} import {alias}")
                else:
                    out.append(f"from {new} import {alias}")
            if node.level and here == here_old:
                pieces = [re.sub(r"^from (\S+)", lambda m: "from " + relative(m.group(1), here, is_pkg), p)
                          for p in pieces]
            out += pieces
            edits.append((node.lineno - 1, node.end_lineno, "".join(f"{ind}{s}\n" for s in out)))
        elif isinstance(node, ast.Import):
            if not any(a.name.startswith(PKG + ".") and map_name(a.name) != a.name for a in node.names):
                continue
            ind = re.match(r"\s*", lines[node.lineno - 1]).group(0)
            alias = ", ".join(map_name(a.name) + (f" as {a.asname}" if a.asname else "") for a in node.names)
            edits.append((node.lineno - 1, node.end_lineno, f"{ind}import {alias}\n"))
    for start, end, new in sorted(edits, reverse=True):
        tail = lines[end - 1]
        if "  #" in tail:
            comment = "  #" + tail.split("  #", 1)[1].rstrip("\n")
            new = new.rstrip("\n") + comment + "\n"
        lines[start:end] = [new]
    return rewrite_dotted("".join(lines))


_DOTTED = re.compile(r"(?<![\w.])" + PKG + r"((?:\.\w+)+)")


def rewrite_dotted(text: str) -> str:
    """tiltfusion.old.attr -> tiltfusion.new.attr in strings, comments, docs (not collisions' attrs
    unless the leaf defines them)."""
    def sub(m):
        name = PKG + m.group(1)
        new = map_name(name)
        if new != name:
            return new
        parts = name.split(".")
        if len(parts) >= 3 and parts[1] in COLLIDE and not is_module(".".join(parts[:3])):
            leaf = FULL[".".join(parts[:2])]
            if parts[2] in defined_names(leaf):
                return leaf + "." + ".".join(parts[2:])
        return name
    text = _DOTTED.sub(sub, text)
    for old, new in LITERAL.items():
        text = text.replace(old, new)
    # file paths in docs: src/tiltfusion/old.py, tiltfusion/old/...
    def psub(m):
        old = m.group(1)
        if old in MAPPING and not (old in COLLIDE and m.group(2) == "/"):
            return f"{PKG}/{MAPPING[old].replace('.', '/')}{m.group(2)}"
        if old in DIRS:
            return f"{PKG}/{DIRS[old]}{m.group(2)}"
        return m.group(0)
    return re.sub(PKG + r"/(\w+)(\.py\b|/)", psub, text)


def rewrite_doc_words(text: str) -> str:
    """Docs only: bare old file names in backticks, and old module names that cannot be
    mistaken for words (`logio.value_limits`, `imu_filter.AxisPremise`)."""
    text = re.sub(r"`(\w+)\.py`", lambda m: f"`{MAPPING[m.group(1)].replace('.', '/')}.py`"
                  if m.group(1) in MAPPING and m.group(1) not in _basenames() else m.group(0), text)
    return re.sub(r"(?<![\w./])(" + "|".join(UNIQUE) + r")\.(\w+)",
                  lambda m: f"{MAPPING[m.group(1)]}.{m.group(2)}" if m.group(2) != "py" else m.group(0), text)


#: old module names that are no English word or new name: rewritten also where written bare
UNIQUE = ("logio", "imu_filter", "sim_logs", "sim_pendulum", "imu_sim", "export_c", "c_codegen", "tuning_plots",
          "matched_fit")


def _basenames() -> set[str]:
    """File names (no .py) in the package now: a bare `name.py` of these may already mean the new file."""
    return {p.stem for p in SRC.rglob("*.py")}


def git_moves() -> None:
    for old, new in list(MAPPING.items()) + [(d, n.replace("/", ".")) for d, n in DIRS.items()]:
        src_d = SRC / Path(*old.split("."))
        src_f = src_d.with_suffix(".py")
        dst = SRC / Path(*new.split("."))
        for s, d in ((src_f, dst.with_suffix(".py")), (src_d, dst)):
            if s.exists() and not (s.is_dir() and old in COLLIDE) and s != d:
                if s.is_dir() and not any(s.iterdir()):
                    continue
                if d.exists() and s.is_dir():
                    for f in s.iterdir():
                        subprocess.run(["git", "mv", str(f), str(d / f.name)], check=True, cwd=ROOT)
                    continue
                d.parent.mkdir(parents=True, exist_ok=True)
                init = d.parent / "__init__.py"
                if not init.exists() and d.parent != SRC:
                    init.write_text(f'"""{d.parent.name}."""\n')
                subprocess.run(["git", "mv", str(s), str(d)], check=True, cwd=ROOT)


def main(argv: list[str]) -> int:
    if "--move" in argv:
        git_moves()
    files = [p for d in ("src", "tests", "benchmarks", "docs", "tools") for p in (ROOT / d).rglob("*.py")
             if "__pycache__" not in p.parts and p.name != "relayout.py"]
    docs = list((ROOT / "docs").rglob("*.md")) + [ROOT / "README.md", ROOT / "mkdocs.yml",
                                                    ROOT / "pyproject.toml"]
    changed = 0
    only_docs = "--docs" in argv
    for p in ([] if only_docs else files) + [d for d in docs if d.exists()]:
        text = p.read_text()
        new = rewrite_python(text, p) if p.suffix == ".py" else rewrite_doc_words(rewrite_dotted(text))
        if new != text:
            p.write_text(new)
            changed += 1
            print("rewrote", p.relative_to(ROOT))
    print(f"{changed} files rewritten")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
