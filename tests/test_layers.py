"""The layers' one-way dependencies (STYLE.md): evjax below identification, the command line on top.

- ``import evjax`` loads neither identification, optax nor matplotlib;
- no module of evjax but its command line imports identification;
- identification uses evjax's public names only (no ``evjax._x`` module,
  no underscored name);
- no module imports an underscored name of another module;
- no import cycle among the modules of evjax or of identification.

Checked on the source with ``ast`` (every import statement, at any depth)
and, for the first, in a fresh interpreter.
"""

import ast
import pathlib
import subprocess
import sys

import pytest

import evjax

ROOT = pathlib.Path(evjax.__file__).resolve().parents[1]
CLI = ("evjax.cli",)


def _modules(package):
    base = ROOT / package
    for path in sorted(base.rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        yield name, ast.parse(path.read_text(), str(path))


def _imports(tree):
    """(module, [names]) of every import in ``tree``, at any depth."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, []
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module, [a.name for a in node.names]


def _is_cli(name):
    return any(name == c or name.startswith(c + ".") for c in CLI)


def test_import_evjax_loads_neither_identification_nor_optax_nor_matplotlib():
    code = ("import sys, evjax; print(sorted(m for m in ('identification', 'optax', 'matplotlib') "
            "if any(k == m or k.startswith(m + '.') for k in sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]", out.stdout


def test_only_the_command_line_of_evjax_imports_identification():
    bad = [(name, mod) for name, tree in _modules("evjax") if not _is_cli(name)
           for mod, _ in _imports(tree) if mod == "identification" or mod.startswith("identification.")]
    assert not bad, bad


def test_identification_uses_public_evjax_names_only():
    bad = []
    for name, tree in _modules("identification"):
        for mod, names in _imports(tree):
            if mod.split(".")[0] != "evjax":
                continue
            if any(part.startswith("_") for part in mod.split(".")) or any(n.startswith("_") for n in names):
                bad.append((name, mod, names))
    assert not bad, bad


def _is_module(mod, name):
    folder = ROOT.joinpath(*mod.split("."))
    return (folder / f"{name}.py").exists() or (folder / name / "__init__.py").exists()


def test_no_underscored_name_is_imported_across_modules():
    """Underscored functions, classes and values stay in their module; a
    package's underscored *modules* (``evjax._math``) are its private
    helpers, shared within the package."""
    bad = []
    for package in ("evjax", "identification"):
        for name, tree in _modules(package):
            for mod, names in _imports(tree):
                if mod.split(".")[0] in ("evjax", "identification"):
                    bad += [(name, mod, n) for n in names
                            if n.startswith("_") and not n.startswith("__") and not _is_module(mod, n)]
    assert not bad, bad


@pytest.mark.parametrize("package", ["evjax", "identification"])
def test_imports_have_no_cycle(package):
    """The modules of each package import each other one way (any import,
    at any depth: a lazy import inside a function closes a cycle too).
    ``from package import module`` depends on that module only (the
    package's ``__init__`` is being imported already)."""
    edges = {}
    for name, tree in _modules(package):
        deps = set()
        for mod, names in _imports(tree):
            if mod == package or mod.startswith(package + "."):
                modules = {f"{mod}.{n}" for n in names if _is_module(mod, n)}
                deps |= modules
                if len(modules) < len(names) or not names:
                    deps.add(mod)
        edges[name] = deps - {name}
    done, path = set(), []

    def visit(node):
        if node in path:
            raise AssertionError(" -> ".join(path[path.index(node):] + [node]))
        if node in done:
            return
        path.append(node)
        for dep in sorted(edges.get(node, ())):
            visit(dep)
        path.pop()
        done.add(node)

    for node in sorted(edges):
        visit(node)
