"""The module map is acyclic and every import follows the layers of docs/ARCHITECTURE.md.

The layers are stated once, in the ```` ```layers ```` block of ``docs/ARCHITECTURE.md``
(see 'Layers' there); this test reads them from there. A module may import from its own
layer and from the layers listed before it, never from a later one.

What counts as an import of a module under ``spoofbench/`` (found with :mod:`ast`, never by
importing anything):

- ``import a.b`` and ``from a import b`` anywhere in the file: at module level, inside
  functions, under ``try`` and under ``if TYPE_CHECKING:`` alike. A type-only import is
  still a dependency of the design (a lower layer that needs a higher layer's type should
  take a protocol or ``Any``), so it is not exempt;
- ``import_module("a.b")`` with a literal name; an f-string name whose literal part names
  a package (``f"spoofbench.commands.{name}"``) imports every module of that package,
  unless the file has a lazy table, whose entries then say what it imports;
- lazy tables: a module-level dict of name → module string in a package that defines
  ``__getattr__`` (``spoofbench._LAZY``, ``spoofbench.learned._EXPORTS``). The table is its
  own node, ``<package>.<table>``, because its imports run only when a name is first
  used, and ``from <package> import NAME`` of a listed name imports the module the table
  names.

Running a package's ``__init__`` before its submodules is not counted as an import of the
package: it happens for every import and the package's own imports are checked anyway.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ARCHITECTURE = REPO / "docs" / "ARCHITECTURE.md"

#: (importing unit, imported unit) → why it is tolerated for now. Each must still occur
#: (a fixed one must be removed from here) and each needs the lead's decision or a fix
#: in files this test's owner does not own.
KNOWN_VIOLATIONS: dict[tuple[str, str], str] = {}


# --------------------------------------------------------------------------- the layers


@dataclass(frozen=True)
class Layers:
    """The ordered layers: ``order`` lists layer names lowest first; ``units`` maps each
    listed module or package to its layer."""

    order: tuple[str, ...]
    units: dict[str, str]
    root: str

    def unit_of(self, module: str) -> str | None:
        """The listed name that covers ``module``: itself, else its longest listed package
        prefix. The root package covers only its own body, so a new top-level module must
        be listed to be placed."""
        if module in self.units:
            return module
        parts = module.split(".")
        for n in range(len(parts) - 1, 1, -1):
            prefix = ".".join(parts[:n])
            if prefix in self.units:
                return prefix
        return None

    def rank(self, unit: str) -> int:
        return self.order.index(self.units[unit])


def parse_layers(text: str, source: str) -> Layers:
    """Read the ```` ```layers ```` block: ``<layer> <module> <module> …`` per line, lowest
    first; ``#`` starts a comment; an indented line continues the previous layer."""
    blocks = re.findall(r"^```layers[ \t]*\n(.*?)^```", text, flags=re.S | re.M)
    if len(blocks) != 1:
        raise AssertionError(f"{source}: needs exactly one ```layers block, found {len(blocks)}")
    order: list[str] = []
    units: dict[str, str] = {}
    for line in blocks[0].splitlines():
        body = line.split("#", 1)[0]
        if not body.strip():
            continue
        words = body.split()
        if not body[0].isspace():
            layer, words = words[0], words[1:]
            if layer in order:
                raise AssertionError(f"{source}: layer {layer!r} is listed twice")
            order.append(layer)
        elif not order:
            raise AssertionError(f"{source}: continuation line before any layer: {line!r}")
        for unit in words:
            if unit in units:
                raise AssertionError(
                    f"{source}: {unit} is in layers {units[unit]!r} and {order[-1]!r}"
                )
            units[unit] = order[-1]
    roots = {unit.split(".")[0] for unit in units}
    if len(roots) != 1:
        raise AssertionError(f"{source}: the layers name more than one package: {roots}")
    return Layers(tuple(order), units, roots.pop())


# --------------------------------------------------------------------------- the imports


@dataclass(frozen=True)
class Import:
    importer: str
    imported: str
    where: str  # file:line
    how: str


def module_files(package_dir: Path) -> dict[str, Path]:
    """Every module of the package at ``package_dir``, by dotted name."""
    root = package_dir.name
    found: dict[str, Path] = {}
    for path in sorted(package_dir.rglob("*.py")):
        rel = path.relative_to(package_dir).with_suffix("")
        parts = [root, *rel.parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        found[".".join(parts)] = path
    return found


def _is_package(name: str, files: dict[str, Path]) -> bool:
    return name in files and files[name].name == "__init__.py"


def lazy_tables(name: str, tree: ast.Module, files: dict[str, Path]) -> dict[str, dict[str, str]]:
    """Module-level dicts of name → module of a package with ``__getattr__`` (PEP 562)."""
    if not _is_package(name, files):
        return {}
    if not any(isinstance(n, ast.FunctionDef) and n.name == "__getattr__" for n in tree.body):
        return {}
    tables: dict[str, dict[str, str]] = {}
    for node in tree.body:
        target = node.targets[0] if isinstance(node, ast.Assign) else getattr(node, "target", None)
        value = getattr(node, "value", None)
        if not (isinstance(target, ast.Name) and isinstance(value, ast.Dict)):
            continue
        pairs = list(zip(value.keys, value.values, strict=True))
        if not pairs or not all(
            isinstance(k, ast.Constant)
            and isinstance(k.value, str)
            and isinstance(v, ast.Constant)
            and isinstance(v.value, str)
            for k, v in pairs
        ):
            continue
        resolved = {}
        for k, v in pairs:
            for candidate in (v.value, f"{name}.{v.value}"):
                if candidate in files:
                    resolved[k.value] = candidate
                    break
            else:
                raise AssertionError(
                    f"{files[name]}:{v.lineno}: lazy table {target.id} names {v.value!r}, "
                    "which is not a module of the package"
                )
        tables[target.id] = resolved
    return tables


def _absolute(name: str, files: dict[str, Path], node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = name if _is_package(name, files) else name.rsplit(".", 1)[0]
    for _ in range(node.level - 1):
        base = base.rsplit(".", 1)[0]
    return f"{base}.{node.module}" if node.module else base


def _import_module_target(node: ast.Call, name: str) -> tuple[str, bool] | None:
    """``(target, is_prefix)`` of an ``import_module(...)`` call, or None."""
    func = node.func
    called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
    if called != "import_module" or not node.args:
        return None
    arg = node.args[0]
    if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
        return arg.value, False
    if isinstance(arg, ast.JoinedStr):
        prefix = ""
        for part in arg.values:
            if isinstance(part, ast.Constant):
                prefix += str(part.value)
            elif isinstance(part.value, ast.Name) and part.value.id == "__name__":
                prefix += name
            else:
                break
        return prefix, True
    return None


def imports_of(name: str, path: Path, files: dict[str, Path]) -> Iterator[Import]:
    """Every import of a module of the package by ``name`` (see the module doc)."""
    root = name.split(".")[0]
    tree = _tree(path)
    shown = path.relative_to(files[root].parent.parent).as_posix()
    tables = lazy_tables(name, tree, files)
    for table, entries in tables.items():
        for key, target in entries.items():
            yield Import(f"{name}.{table}", target, shown, f"lazy table {table}[{key!r}]")

    def within(target: str) -> bool:
        return target == root or target.startswith(root + ".")

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if within(alias.name):
                    yield Import(name, alias.name, f"{shown}:{node.lineno}", f"import {alias.name}")
        elif isinstance(node, ast.ImportFrom):
            base = _absolute(name, files, node)
            if not within(base):
                continue
            lazy = (
                list(lazy_tables(base, _tree(files[base]), files).values()) if base in files else []
            )
            targets: dict[str, list[str]] = {}
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                if sub in files:
                    target = sub
                else:
                    target = next((t[alias.name] for t in lazy if alias.name in t), base)
                targets.setdefault(target, []).append(alias.name)
            for target, names in targets.items():
                how = f"from {base} import {', '.join(names)}"
                yield Import(name, target, f"{shown}:{node.lineno}", how)
        elif isinstance(node, ast.Call):
            found = _import_module_target(node, name)
            if found is None or not within(found[0].rstrip(".")):
                continue
            target, is_prefix = found
            how = f"import_module({target!r}{'…' if is_prefix else ''})"
            if not is_prefix:
                yield Import(name, target, f"{shown}:{node.lineno}", how)
            elif not tables:  # a lazy table says what the dynamic import loads
                package = target.rstrip(".")
                for module in files:
                    if (
                        module.startswith(package + ".")
                        and module.count(".") == package.count(".") + 1
                    ):
                        yield Import(name, module, f"{shown}:{node.lineno}", how)


_TREES: dict[Path, ast.Module] = {}


def _tree(path: Path) -> ast.Module:
    if path not in _TREES:
        _TREES[path] = ast.parse(path.read_text(), filename=str(path))
    return _TREES[path]


def all_imports(package_dir: Path) -> tuple[dict[str, Path], list[Import]]:
    files = module_files(package_dir)
    found = [imp for name, path in files.items() for imp in imports_of(name, path, files)]
    return files, found


# --------------------------------------------------------------------------- the checks


def unplaced(layers: Layers, files: Iterable[str], found: list[Import]) -> list[str]:
    """Modules (and lazy tables) that no layer covers, and listed names that do not exist."""
    problems = []
    nodes = set(files) | {imp.importer for imp in found}
    for module in sorted(nodes):
        if layers.unit_of(module) is None:
            problems.append(f"{module} is in no layer")
    for unit in layers.units:
        if not any(n == unit or n.startswith(unit + ".") for n in nodes):
            problems.append(f"{unit} (layer {layers.units[unit]}) is not a module of the package")
    return problems


def violations(layers: Layers, found: list[Import], files: dict[str, Path]) -> list[str]:
    """One line per import of a higher layer: importer, imported, both layers, where."""
    lines = []
    for imp in found:
        if imp.imported not in files:
            lines.append(
                f"{imp.importer} imports {imp.imported}, which is not a module ({imp.how})"
            )
            continue
        src, dst = layers.unit_of(imp.importer), layers.unit_of(imp.imported)
        if src is None or dst is None or layers.rank(dst) <= layers.rank(src):
            continue
        if (src, dst) in KNOWN_VIOLATIONS:
            continue
        lines.append(
            f"{imp.importer} (layer {layers.units[src]}) imports {imp.imported} "
            f"(layer {layers.units[dst]}, higher) at {imp.where}: {imp.how}"
        )
    return sorted(set(lines))


def unit_graph(layers: Layers, found: list[Import]) -> dict[str, set[str]]:
    """Edges between the listed units (each module and lazy table mapped to its unit)."""
    graph: dict[str, set[str]] = {unit: set() for unit in layers.units}
    for imp in found:
        src, dst = layers.unit_of(imp.importer), layers.unit_of(imp.imported)
        if src and dst and src != dst:
            graph[src].add(dst)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component with more than one unit, as one cycle in it."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return [_one_cycle(graph, set(c)) for c in components]


def _one_cycle(graph: dict[str, set[str]], component: set[str]) -> list[str]:
    """A concrete cycle through the component's first unit (breadth-first, shortest)."""
    start = min(component)
    paths = {start: [start]}
    queue = [start]
    while queue:
        v = queue.pop(0)
        for w in sorted(graph[v] & component):
            if w == start:
                return [*paths[v], start]
            if w not in paths:
                paths[w] = [*paths[v], w]
                queue.append(w)
    raise AssertionError("unreachable: a strongly connected component has a cycle")


# --------------------------------------------------------------------------- the project


@pytest.fixture(scope="module")
def project() -> tuple[Layers, dict[str, Path], list[Import]]:
    layers = parse_layers(ARCHITECTURE.read_text(), str(ARCHITECTURE))
    files, found = all_imports(REPO / "spoofbench")
    return layers, files, found


def test_every_module_is_in_a_layer_and_every_listed_name_exists(project):
    layers, files, found = project
    assert unplaced(layers, files, found) == []


def test_no_module_imports_from_a_higher_layer(project):
    layers, files, found = project
    assert violations(layers, found, files) == []


def test_known_violations_still_occur(project):
    """A fixed violation must leave KNOWN_VIOLATIONS, so the list never hides a new one."""
    layers, _, found = project
    seen = {(layers.unit_of(i.importer), layers.unit_of(i.imported)) for i in found}
    assert [pair for pair in KNOWN_VIOLATIONS if pair not in seen] == []


def test_the_package_import_graph_has_no_cycle(project):
    layers, _, found = project
    assert cycles(unit_graph(layers, found)) == []


def test_the_checker_sees_the_project_s_imports(project):
    """Guards against a checker that finds nothing: known edges of every kind are seen."""
    layers, _, found = project
    edges = {(i.importer, i.imported, i.how.split()[0]) for i in found}
    assert ("spoofbench.env", "spoofbench.world", "from") in edges  # module level
    assert ("spoofbench.detectors.check", "spoofbench.env", "from") in edges  # in a function
    assert (
        "spoofbench.cli",
        "spoofbench.commands.run",
        "import_module('spoofbench.commands.'…)",
    ) in {(i.importer, i.imported, i.how) for i in found}
    assert ("spoofbench._LAZY", "spoofbench.runner", "lazy") in edges
    assert ("spoofbench.learned._EXPORTS", "spoofbench.learned.train", "lazy") in edges
    assert ("spoofbench.world.cache", "spoofbench", "from") in edges  # __version__
    assert layers.order[0] == "utilities" and layers.order[-1] == "interface"


# --------------------------------------------------------------------------- the checker


def _package(tmp_path: Path, modules: dict[str, str], block: str) -> tuple[Layers, Path]:
    """Write ``modules`` (dotted name → source) as a package under ``tmp_path``; a name
    with submodules (or the root) becomes a package ``__init__.py``."""
    for name, text in modules.items():
        parts = name.split(".")
        is_package = len(parts) == 1 or any(m.startswith(name + ".") for m in modules)
        path = tmp_path.joinpath(*parts, "__init__.py") if is_package else None
        path = path or tmp_path.joinpath(*parts[:-1], parts[-1] + ".py")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return parse_layers(f"# Map\n\n```layers\n{block}```\n", "ARCH.md"), tmp_path / "pkg"


BLOCK = """\
# lowest first
base   pkg.util pkg
low    pkg.low
high   pkg.high pkg.app
"""


def _check(tmp_path: Path, modules: dict[str, str], block: str = BLOCK):
    layers, pkg = _package(tmp_path, modules, block)
    files, found = all_imports(pkg)
    return layers, files, found


def test_checker_passes_a_clean_package_and_fails_each_kind_of_upward_import(tmp_path):
    clean = {
        "pkg": "",
        "pkg.util": "",
        "pkg.low": "from pkg import util\n",
        "pkg.high": "import pkg.low\n",
        "pkg.app": "from importlib import import_module\nimport_module('pkg.high')\n",
    }
    layers, files, found = _check(tmp_path / "clean", clean)
    assert unplaced(layers, files, found) == []
    assert violations(layers, found, files) == []
    assert cycles(unit_graph(layers, found)) == []
    upward = {
        "module level": "import pkg.high\n",
        "function level": "def f():\n    from pkg.high import thing\n",
        "type checking": "import typing\nif typing.TYPE_CHECKING:\n    import pkg.app\n",
        "import_module": "import importlib\ndef f():\n    importlib.import_module('pkg.high')\n",
        "from package": "from pkg import high\n",
    }
    for i, (kind, text) in enumerate(upward.items()):
        layers, files, found = _check(tmp_path / f"up{i}", {**clean, "pkg.low": text})
        (line,) = violations(layers, found, files)
        assert (
            line.startswith("pkg.low (layer low) imports pkg.") and "(layer high, higher)" in line
        )
        assert " at pkg/low.py:" in line, kind


def test_checker_follows_lazy_tables_and_f_string_imports(tmp_path):
    modules = {
        "pkg": (
            "from importlib import import_module\n"
            "_LAZY = {'Thing': 'pkg.high'}\n"
            "def __getattr__(name):\n    return getattr(import_module(_LAZY[name]), name)\n"
        ),
        "pkg.util": "",
        "pkg.low": "",
        "pkg.high": "",
        "pkg.app": "",
    }
    layers, files, found = _check(tmp_path / "a", modules)
    assert unplaced(layers, files, found) == ["pkg._LAZY is in no layer"]  # root: body only
    in_low = BLOCK.replace("low    pkg.low", "low    pkg.low pkg._LAZY")
    layers, files, found = _check(tmp_path / "b", modules, in_low)
    assert violations(layers, found, files) == [
        "pkg._LAZY (layer low) imports pkg.high (layer high, higher) at pkg/__init__.py: "
        "lazy table _LAZY['Thing']"
    ]
    in_high = BLOCK.replace("high   pkg.high pkg.app", "high   pkg.high pkg.app pkg._LAZY")
    layers, files, found = _check(tmp_path / "c", modules, in_high)
    assert unplaced(layers, files, found) == [] and violations(layers, found, files) == []
    # `from pkg import Thing` imports what the table names: pkg.high.
    thing = {**modules, "pkg.low": "from pkg import Thing\n"}
    layers, files, found = _check(tmp_path / "e", thing, in_high)
    (line,) = violations(layers, found, files)
    assert line.startswith(
        "pkg.low (layer low) imports pkg.high (layer high, higher) at pkg/low.py:1"
    )
    # An f-string import_module of a package imports each of its modules.
    sub = {
        "pkg": "",
        "pkg.util": "",
        "pkg.low": "from importlib import import_module\n"
        "def f(n):\n    return import_module(f'pkg.app.{n}')\n",
        "pkg.high": "",
        "pkg.app": "",
        "pkg.app.one": "",
        "pkg.app.two": "",
    }
    layers, files, found = _check(tmp_path / "d", sub)
    assert [v.split(" imports ")[1].split()[0] for v in violations(layers, found, files)] == [
        "pkg.app.one",
        "pkg.app.two",
    ]


def test_checker_finds_cycles_unplaced_modules_and_stale_names(tmp_path):
    modules = {
        "pkg": "",
        "pkg.util": "",
        "pkg.low": "",
        "pkg.high": "def f():\n    import pkg.app\n",
        "pkg.app": "import pkg.high\n",  # same layer: allowed, but a cycle
        "pkg.extra": "",
    }
    layers, files, found = _check(tmp_path, modules, BLOCK + "top pkg.gone\n")
    assert violations(layers, found, files) == []
    assert cycles(unit_graph(layers, found)) == [["pkg.app", "pkg.high", "pkg.app"]]
    assert unplaced(layers, files, found) == [
        "pkg.extra is in no layer",
        "pkg.gone (layer top) is not a module of the package",
    ]


def test_layers_block_is_parsed_with_comments_and_continuation_lines():
    text = "x\n```layers\n# c\nbase pkg.a  # the base\n     pkg.b\nnext pkg.c\n```\n"
    layers = parse_layers(text, "doc")
    assert layers.order == ("base", "next")
    assert layers.units == {"pkg.a": "base", "pkg.b": "base", "pkg.c": "next"}
    with pytest.raises(AssertionError, match="exactly one"):
        parse_layers("no block", "doc")
    with pytest.raises(AssertionError, match="pkg.a is in layers 'base' and 'next'"):
        parse_layers("```layers\nbase pkg.a\nnext pkg.a\n```\n", "doc")


def test_checker_reports_an_import_of_a_module_that_does_not_exist(tmp_path):
    modules = {"pkg": "", "pkg.util": "", "pkg.low": "from pkg.gone import x\n", "pkg.high": ""}
    modules["pkg.app"] = ""
    layers, files, found = _check(tmp_path, modules)
    assert violations(layers, found, files) == [
        "pkg.low imports pkg.gone, which is not a module (from pkg.gone import x)"
    ]
