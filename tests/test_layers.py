"""The layers point one way: core/ (the algorithms) never imports the app's layers, viz/ (the
figures) depends on core only, and pages/ use both."""

import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
APP_LAYERS = {"streamlit", "plotly", "viz", "pages", "app"}
ENTRY_POINTS = {"core/cli/commands.py"}  # the command line: writes sweep.html through viz


def imports(path: Path) -> set[str]:
    """Every module name an ``import`` in the file names, at any depth (lazy ones too)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


def modules(folder: str) -> list[Path]:
    return sorted(p for p in (ROOT / folder).rglob("*.py") if "__pycache__" not in p.parts)


def test_no_module_of_core_imports_the_app_its_figures_or_plotly():
    found = {p.relative_to(ROOT).as_posix(): sorted(n for n in imports(p)
                                                    if n.split(".")[0] in APP_LAYERS)
             for p in modules("core")}
    bad = {path: names for path, names in found.items()
           if names and path not in ENTRY_POINTS}
    assert not bad, bad
    assert found["core/cli/commands.py"] == ["viz.figures"]  # and only where it writes sweep.html


def test_viz_depends_on_core_only_and_never_on_the_pages():
    names = set().union(*(imports(p) for p in modules("viz")))
    assert not {n for n in names if n.split(".")[0] in {"streamlit", "pages", "app"}}, names
    assert any(n.startswith("core") for n in names)


def test_importing_every_module_of_core_brings_in_no_app_layer():
    # in a fresh interpreter: streamlit, viz, plotly and Dash stay out, Open3D's plotly
    # viewer too, which loads at its first use (core.runtime.deferred)
    names = [p.relative_to(ROOT).with_suffix("").as_posix().replace("/", ".")
             for p in modules("core")]
    names = [n.removesuffix(".__init__") for n in names]
    script = (
        "import importlib, json, sys\n"
        f"for name in {names!r}:\n"
        "    importlib.import_module(name)\n"
        "import numpy, open3d\n"
        "top = {m.split('.')[0] for m in sys.modules}\n"
        "seen = {name: name in top for name in\n"
        "        ('streamlit', 'viz', 'pages', 'plotly', 'dash', 'open3d')}\n"
        "cloud = open3d.geometry.PointCloud(open3d.utility.Vector3dVector(numpy.eye(3)))\n"
        "from concurrent.futures import ThreadPoolExecutor\n"
        "with ThreadPoolExecutor(3) as pool:  # three first uses at once: one load\n"
        "    figures = list(pool.map(lambda _: open3d.visualization.get_plotly_fig([cloud]),\n"
        "                            range(3)))\n"
        "seen['figures'] = sorted({type(f).__name__ for f in figures})\n"
        "print(json.dumps(seen))\n")
    result = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    seen = json.loads(result.stdout.strip().splitlines()[-1])
    assert seen == {"streamlit": False, "viz": False, "pages": False, "plotly": False,
                    "dash": False, "open3d": True, "figures": ["Figure"]}, seen


def module_name(path: Path) -> str:
    return path.relative_to(ROOT).with_suffix("").as_posix().replace("/", ".").removesuffix(
        ".__init__")


def import_graph(folder: str = "core") -> dict[str, set[str]]:
    """Each module of ``folder`` -> the modules of it that it imports, at any depth (an
    import inside a function, or one only for type checking, counts as much as one at the
    top): ``from core.x import y`` names core.x.y where that is a module, else core.x."""
    known = {module_name(p) for p in modules(folder)}
    graph = {}
    for path in modules(folder):
        edges = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                edges |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                edges |= {f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in known
                          else node.module for a in node.names}
        graph[module_name(path)] = {n for n in edges if n in known} - {module_name(path)}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles of ``graph``: each strongly connected component of more than one
    module (Tarjan's algorithm), sorted."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(node):
        index[node] = low[node] = len(index)
        stack.append(node)
        on.add(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while (top := stack.pop()) != node:
                on.discard(top)
                component.append(top)
            on.discard(node)
            if component:
                found.append(sorted(component + [node]))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(found)


def test_the_import_graph_of_core_has_no_cycle_counting_imports_inside_functions():
    graph = import_graph("core")
    assert len(graph) > 40 and "core.feedback.loop" in graph["core.runtime.plan_cache"]
    assert cycles(graph) == []
    # the check finds a cycle where there is one: kept_files importing what imports it
    (found,) = cycles({**graph, "core.runtime.kept_files": {"core.runtime.plan_cache"}})
    assert {"core.runtime.kept_files", "core.feedback.loop", "core.runtime.plan_cache"} <= set(
        found)


def test_no_module_outside_a_package_imports_its_private_names():
    bad = []
    for folder in ("core", "pages", "viz", "tests", "benchmarks"):
        for path in modules(folder):
            package = module_name(path).rsplit(".", 1)[0]
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module \
                        and node.module.startswith("core.") and not (
                            node.module.startswith(package + ".") or node.module == package):
                    bad += [f"{module_name(path)}: {node.module}.{a.name}"
                            for a in node.names if a.name.startswith("_")]
    assert not bad, bad


def test_core_is_packages_by_concern_with_few_top_modules_and_none_long():
    top = sorted(p.name for p in (ROOT / "core").glob("*.py"))
    packages = sorted(p.parent.name for p in (ROOT / "core").glob("*/__init__.py"))
    assert len(top) <= 12, top
    assert packages == ["cli", "evaluation", "feedback", "model", "planning", "robot",
                        "runtime", "scanner"]
    lines = {module_name(p): len(p.read_text().splitlines()) for p in modules("core")}
    assert max(lines.values()) <= 700, max(lines.items(), key=lambda item: item[1])
    for package in packages:  # each package says what it holds
        assert ast.get_docstring(ast.parse((ROOT / "core" / package / "__init__.py").read_text()))


def positional_counts(folder: str = "core") -> list[tuple[str, int, bool]]:
    """Every function of ``folder``: its "module:line:name", its positional parameters (self
    and cls aside) and whether it is a compiled kernel (decorated ``@jit``)."""
    counts = []
    for path in modules(folder):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                names = [a.arg for a in node.args.posonlyargs + node.args.args]
                compiled = any(isinstance(d, ast.Name) and d.id == "jit"
                               for d in node.decorator_list)
                counts.append((f"{module_name(path)}:{node.lineno}:{node.name}",
                               len([n for n in names if n not in ("self", "cls")]), compiled))
    return counts


def test_no_function_takes_more_than_eight_positional_parameters_a_kernel_twelve():
    counts = positional_counts()
    over = [(name, n) for name, n, compiled in counts if n > (12 if compiled else 8)]
    assert over == [], over
    # the check sees the kernels as kernels, and the records in their place
    by_name = {name.split(":")[0] + ":" + name.split(":")[2]: (n, compiled)
               for name, n, compiled in counts}
    assert by_name["core.scanner.exposure:_limits"] == (12, True)
    assert by_name["core.model.reflectance:phong"] == (5, False)
    assert by_name["core.model.reflectance:phong_level"] == (6, True)


def test_below_the_command_line_settings_travel_as_records_not_dicts():
    # core.settings builds the records from dotted names; the command line reads them
    loose = []
    for path in modules("core"):
        if "cli" in path.relative_to(ROOT).parts or path.name == "settings.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for a in node.args.posonlyargs + node.args.args + node.args.kwonlyargs:
                    if a.arg == "values" and a.annotation is not None and "dict" in ast.unparse(
                            a.annotation):
                        loose.append(f"{module_name(path)}:{node.name}")
    assert loose == [], loose


def test_top_level_definitions_stand_two_blank_lines_apart():
    # PEP 8's two blank lines around a module's functions and classes (a split once lost them)
    folders = ("core", "viz", "pages", "tests", "benchmarks", "sample_parts")
    crowded = []
    for path in [ROOT / "app.py"] + [p for folder in folders for p in modules(folder)]:
        lines = path.read_text().splitlines()
        body = ast.parse("\n".join(lines), str(path)).body
        for before, node in zip(body, body[1:]):
            if not any(isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
                       for n in (before, node)):
                continue
            line = min([node.lineno] + [d.lineno for d in
                                        getattr(node, "decorator_list", [])]) - 2
            while line >= 0 and lines[line].lstrip().startswith("#"):
                line -= 1  # a comment above a definition belongs to it
            if lines[line].strip() or lines[line - 1].strip():
                crowded.append(f"{path.relative_to(ROOT)}:{line + 2}")
    assert crowded == [], crowded
