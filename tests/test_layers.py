"""The layers as the guide draws them: the model (`sim_core`) imports nothing of the application,
no package imports in a circle (a module-level or a late import alike), and the application's
lower layers (studies, I/O, the live runner, the service) never import the servers above them."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def import_graph(package: str) -> dict[str, set[str]]:
    """Each module of `package` and the modules of the project it imports anywhere in it."""
    modules = {}
    for path in (ROOT / package).rglob("*.py"):
        name = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        modules[name] = path
    graph = {}
    for name, path in modules.items():
        here = name if path.name == "__init__.py" else name.rpartition(".")[0]
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                base = here.split(".")[:len(here.split(".")) - node.level + 1] if node.level else []
                target = ".".join(base + ([node.module] if node.module else []))
                inner = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in modules]
                found.update(inner or [target])
            elif isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
        graph[name] = {t for t in found if t.split(".")[0] in ("sim_core", "shev_dash") and t != name}
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan)."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_no_package_imports_in_a_circle():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]  # the check can see one
    for package in ("sim_core", "shev_dash"):
        assert circles(import_graph(package)) == [], package


def test_the_model_imports_nothing_of_the_application():
    for module, imported in import_graph("sim_core").items():
        assert not {t for t in imported if t.startswith("shev_dash")}, module


def test_the_lower_layers_never_import_the_servers():
    for module, imported in import_graph("shev_dash").items():
        if module.split(".")[1:2] in (["studies"], ["io"], ["live"], ["service"], ["hil"]):
            assert not {t for t in imported if t.startswith("shev_dash.server")}, module


MAX_POSITIONAL = 12  # a run's settings travel in a RunSpec; wider calls take keyword-only options


def test_no_function_takes_more_than_a_dozen_positional_arguments():
    wide = []
    for package in ("sim_core", "shev_dash"):
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    positional = [a.arg for a in node.args.posonlyargs + node.args.args if a.arg not in ("self", "cls")]
                    if len(positional) > MAX_POSITIONAL:
                        wide.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({len(positional)})")
    assert not wide, wide
