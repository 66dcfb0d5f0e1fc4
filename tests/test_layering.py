"""The import rule of docs/architecture.md ("Layers"), checked on the source with ``ast``.

- ``hdl`` and ``analog_models`` import neither ``tb`` nor each other;
- inside ``tb``, imports flow ``app -> studies -> bridge -> verif -> io``: a module imports its
  own layer or a lower one, never a higher one;
- no import cycle between project modules (function-local imports count: a cycle hidden inside a
  function is still a cycle);
- no module imports another module's ``_private`` name, neither ``from m import _x`` nor
  ``m._x`` on an imported module (tests and benchmarks included);
- sizes: no ``tb`` file over ``MAX_FILE_LINES`` lines and no function anywhere over
  ``MAX_FUNCTION_LINES`` lines of code (its docstring not counted), unless its docstring says
  why (``Long because``).

The checker is a small function over a folder so that the tests at the bottom can show it fails
on each kind of violation.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hdl", "analog_models", "tb")
#: layer order inside tb/, lowest first
TB_LAYERS = ("io", "verif", "bridge", "studies", "app")
MAX_FILE_LINES = 650
MAX_FUNCTION_LINES = 130


def module_name(root, path):
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules(root, packages=PACKAGES):
    """``{dotted name: path}`` of every module of the project packages under ``root``."""
    mods = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            mods[module_name(root, path)] = path
    return mods


def _resolve_from(node, importer, is_package):
    """Absolute module named by an ``ImportFrom`` (relative levels resolved)."""
    if not node.level:
        return node.module
    base = importer.split(".")
    if not is_package:
        base = base[:-1]
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(path, importer, modules):
    """Yield ``(line, target module, imported name or None)`` for every import in ``path`` that
    names a project module; ``name`` is the name taken from it (``from m import name``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] in PACKAGES:
                    yield node.lineno, alias.name, None
        elif isinstance(node, ast.ImportFrom):
            target = _resolve_from(node, importer, path.name == "__init__.py")
            if target is None or target.split(".")[0] not in PACKAGES:
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                if sub in modules:
                    yield node.lineno, sub, None
                else:
                    yield node.lineno, target, alias.name


def private_attribute_uses(path, modules):
    """``(line, module, name)`` for ``alias._name`` where ``alias`` is an imported project
    module."""
    tree = ast.parse(path.read_text(), filename=str(path))
    aliases = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in modules:
                    aliases[a.asname or a.name] = a.name
        elif isinstance(node, ast.ImportFrom) and node.module:
            for a in node.names:
                full = f"{node.module}.{a.name}"
                if full in modules:
                    aliases[a.asname or a.name] = full
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _is_private(node.attr):
            dotted = _dotted(node.value)
            if dotted in aliases:
                yield node.lineno, aliases[dotted], node.attr


def _dotted(node):
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        inner = _dotted(node.value)
        return None if inner is None else f"{inner}.{node.attr}"
    return None


def _is_private(name):
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def layer_of(module):
    """Rank of a module: ``None`` outside ``tb``; ``-1`` for ``tb`` itself."""
    parts = module.split(".")
    if parts[0] != "tb":
        return None
    if len(parts) == 1:
        return -1
    if parts[1] not in TB_LAYERS:
        return len(TB_LAYERS)     # a module directly in tb/: above everything, flagged below
    return TB_LAYERS.index(parts[1])


def _owner(module, modules):
    """The module an import of ``module`` lands in (a name inside it, or a package)."""
    while module and module not in modules:
        module = module.rpartition(".")[0]
    return module


def check(root, extra_dirs=()):
    """Every violation of the rule under ``root``, as readable strings."""
    modules = project_modules(root)
    problems = []
    graph = {m: set() for m in modules}
    for mod, path in modules.items():
        rel = path.relative_to(root)
        top = mod.split(".")[0]
        if top == "tb" and mod != "tb" and mod.split(".")[1] not in TB_LAYERS:
            problems.append(f"{rel}: module outside the layers {TB_LAYERS}")
        for line, target, name in imports_of(path, mod, modules):
            dst = _owner(target, modules)
            if not dst or dst == mod:
                continue
            graph[mod].add(dst)
            dtop = dst.split(".")[0]
            if top in ("hdl", "analog_models") and dtop != top:
                problems.append(f"{rel}:{line}: {top} imports {dst}")
            lm, ld = layer_of(mod), layer_of(dst)
            if lm is not None and ld is not None and ld > lm and lm >= 0:
                problems.append(f"{rel}:{line}: upward import {mod} -> {dst}")
            if name and _is_private(name):
                problems.append(f"{rel}:{line}: imports private {dst}.{name}")
        for line, target, name in private_attribute_uses(path, modules):
            if target != mod:
                problems.append(f"{rel}:{line}: uses private {target}.{name}")
    problems += [f"import cycle: {' -> '.join(c)}" for c in cycles(graph)]
    for d in extra_dirs:
        for path in sorted((root / d).rglob("*.py")):
            rel = path.relative_to(root)
            me = module_name(root, path)
            for line, target, name in imports_of(path, me, modules):
                if name and _is_private(name):
                    problems.append(f"{rel}:{line}: imports private {_owner(target, modules)}"
                                    f".{name}")
            for line, target, name in private_attribute_uses(path, modules):
                problems.append(f"{rel}:{line}: uses private {target}.{name}")
    return problems


def cycles(graph):
    """One representative cycle per strongly connected component (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def strongconnect(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp) + [sorted(comp)[0]])

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)
    return out


def _docstring_lines(node):
    """Lines of a function's docstring: the limit is on code, not on documentation."""
    body = node.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
            and isinstance(body[0].value.value, str):
        return body[0].end_lineno - body[0].lineno + 1
    return 0


def size_problems(root):
    problems = []
    for path in sorted((root / "tb").rglob("*.py")):
        text = path.read_text()
        tree = ast.parse(text)
        rel = path.relative_to(root)
        doc = ast.get_docstring(tree) or ""
        n = len(text.splitlines())
        if n > MAX_FILE_LINES and "Long because" not in doc:
            problems.append(f"{rel}: {n} lines (limit {MAX_FILE_LINES})")
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    n = node.end_lineno - node.lineno + 1 - _docstring_lines(node)
                    if n > MAX_FUNCTION_LINES and \
                            "Long because" not in (ast.get_docstring(node) or ""):
                        problems.append(f"{path.relative_to(root)}:{node.lineno}: "
                                        f"{node.name} is {n} lines (limit {MAX_FUNCTION_LINES})")
    return problems


# ------------------------------------------------------------------------- the project itself
def test_the_project_follows_the_import_rule():
    problems = check(ROOT, extra_dirs=("tests", "benchmarks"))
    assert not problems, "\n".join(problems)


def test_no_oversized_file_or_function():
    problems = size_problems(ROOT)
    assert not problems, "\n".join(problems)


# ---------------------------------------------------------------- the checker catches each kind
def _tree(tmp_path, files):
    for name, text in files.items():
        p = tmp_path / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir(exist_ok=True)
        (tmp_path / pkg / "__init__.py").touch()
    for layer in TB_LAYERS:
        (tmp_path / "tb" / layer).mkdir(exist_ok=True)
        (tmp_path / "tb" / layer / "__init__.py").touch()
    return tmp_path


def test_a_clean_tree_has_no_problem(tmp_path):
    root = _tree(tmp_path, {"tb/app/cli.py": "from tb.studies.tune import tune\nimport hdl\n",
                            "tb/studies/tune.py": "from tb.io.atomic import write\n"
                                                  "def tune(): pass\n",
                            "tb/io/atomic.py": "def write(): pass\n"})
    assert check(root) == []


@pytest.mark.parametrize("files, expected", [
    ({"tb/io/vcd.py": "from tb.verif.backend import SimBackend\n",
      "tb/verif/backend.py": "SimBackend = 1\n"},
     "tb/io/vcd.py:1: upward import tb.io.vcd -> tb.verif.backend"),
    ({"tb/verif/a.py": "def f():\n    from tb.app import cli\n", "tb/app/cli.py": ""},
     "tb/verif/a.py:2: upward import tb.verif.a -> tb.app.cli"),
    ({"hdl/core.py": "import analog_models.opamp\n", "analog_models/opamp.py": ""},
     "hdl/core.py:1: hdl imports analog_models.opamp"),
    ({"tb/bridge/a.py": "from tb.bridge.b import x\n",
      "tb/bridge/b.py": "def g():\n    from tb.bridge.a import y\n"},
     "import cycle: tb.bridge.a -> tb.bridge.b -> tb.bridge.a"),
    ({"tb/studies/a.py": "from tb.studies.b import _helper\n", "tb/studies/b.py": ""},
     "tb/studies/a.py:1: imports private tb.studies.b._helper"),
    ({"tb/studies/a.py": "from tb.studies import b\nb._helper()\n", "tb/studies/b.py": ""},
     "tb/studies/a.py:2: uses private tb.studies.b._helper"),
    ({"tb/stray.py": ""}, "tb/stray.py: module outside the layers"),
])
def test_the_checker_finds_each_violation(tmp_path, files, expected):
    problems = check(_tree(tmp_path, files))
    assert any(p.startswith(expected) for p in problems), problems


def test_the_checker_finds_private_imports_in_tests(tmp_path):
    root = _tree(tmp_path, {"tb/io/vcd.py": "", "tests/test_x.py":
                            "from tb.io.vcd import _parse\n"})
    assert check(root, extra_dirs=("tests",)) == [
        "tests/test_x.py:1: imports private tb.io.vcd._parse"]


def test_size_limits_are_enforced(tmp_path):
    body = "".join(f"    x{i} = {i}\n" for i in range(MAX_FUNCTION_LINES + 1))
    root = _tree(tmp_path, {"tb/io/big.py": "def f():\n" + body})
    problems = size_problems(root)
    assert any("f is" in p for p in problems)
    long_file = "\n" * (MAX_FILE_LINES + 1)
    root = _tree(tmp_path, {"tb/io/long.py": long_file})
    assert any(p.startswith("tb/io/long.py:") for p in size_problems(root))
    root = _tree(tmp_path, {"tb/io/long.py": '"""Long because: a table."""' + long_file})
    assert not any(p.startswith("tb/io/long.py:") for p in size_problems(root))
