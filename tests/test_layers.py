"""The package's imports form a DAG of layers (issue 27).

Every ``import`` / ``from ... import`` statement of every module of ``dslam/`` is read with
``ast`` (function and class bodies included, ``if TYPE_CHECKING`` too) and resolved to the
dslam module it names (``from dslam.filter import core`` -> ``dslam.filter.core``). Three rules:

1. a module imports only modules of its own layer or of a lower one (:data:`LAYERS`, lowest
   first), and every module belongs to a layer;
2. the module graph has no cycle, inside a layer either;
3. no dslam module is imported inside a function: imports go at the top of the module, so that
   the layers can be read there (a function-level import was the usual way to hide a cycle).
   Optional heavy third-party dependencies (matplotlib, scipy.optimize, ...) may still be
   imported where they are used; :data:`FUNCTION_IMPORTS_ALLOWED` would list exceptions (none).

Imports by string (``importlib.import_module``, the CLI's ``__import__`` discovery of
sub-commands) are not statements and are not checked.
"""

from __future__ import annotations

import ast
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "dslam"

#: Layers, lowest first: a module may import its own layer or a lower one. A module belongs to
#: the layer of the longest prefix that names it (``dslam.learn.cli`` is CLI code, so ``cli``);
#: ``dslam`` names the package entry only.
LAYERS = (
    ("io", ("dslam.io", "dslam.errors", "dslam.device")),
    ("config", ("dslam.config",)),
    ("models", ("dslam.models",)),
    ("filter", ("dslam.filter",)),
    ("reference", ("dslam.reference",)),
    ("data", ("dslam.data",)),
    ("metrics", ("dslam.metrics",)),
    ("pipeline", ("dslam.pipeline",)),
    ("learn", ("dslam.learn",)),
    ("experiments", ("dslam.experiments",)),
    ("cli", ("dslam.cli", "dslam.learn.cli", "dslam.experiments.sweep_cli")),
    ("api", ("dslam",)),  # the package entry (dslam/__init__.py): the public API
)

#: (importing module, imported module) pairs allowed inside a function body, with the reason.
FUNCTION_IMPORTS_ALLOWED: dict = {}


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def read_sources(root: Path = PACKAGE) -> dict:
    """{module name: source text} of every ``.py`` file under ``root``."""
    return {module_name(p, root): p.read_text() for p in sorted(root.rglob("*.py"))}


def layer_of(mod: str) -> int:
    best, best_len = None, -1
    for i, (_, prefixes) in enumerate(LAYERS):
        for pre in prefixes:
            hit = mod == pre or (pre != "dslam" and mod.startswith(pre + "."))  # the entry: itself only
            if hit and len(pre) > best_len:
                best, best_len = i, len(pre)
    if best is None:
        raise KeyError(mod)
    return best


def _function_nodes(tree) -> set:
    inner = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            inner.update(id(n) for n in ast.walk(node) if n is not node)
    return inner


def imports_of(mod: str, source: str, modules: set, is_package: bool) -> list:
    """[(imported dslam module, line, inside a function)] of one module's source."""
    tree = ast.parse(source)
    in_func = _function_nodes(tree)
    out = []

    def resolve(name: str) -> str:
        # the longest prefix of ``name`` that is a module of the package
        parts = name.split(".")
        for k in range(len(parts), 0, -1):
            cand = ".".join(parts[:k])
            if cand in modules:
                return cand
        return name

    for node in ast.walk(tree):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = mod.split(".") if is_package else mod.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                pkg = ".".join(base + ([node.module] if node.module else []))
            else:
                pkg = node.module or ""
            # ``from pkg import sub``: the submodule if there is one, else the package
            targets = [f"{pkg}.{a.name}" if f"{pkg}.{a.name}" in modules else pkg for a in node.names]
        for t in targets:
            if t == "dslam" or t.startswith("dslam."):
                out.append((resolve(t), node.lineno, id(node) in in_func))
    return out


def import_graph(sources: dict) -> dict:
    """{module: [(imported module, line, in function)]}, self-imports dropped."""
    modules = set(sources)
    graph = {}
    for mod, src in sources.items():
        is_pkg = mod == "dslam" or any(m.startswith(mod + ".") for m in modules)
        graph[mod] = [e for e in imports_of(mod, src, modules, is_pkg) if e[0] != mod]
    return graph


def violations(sources: dict) -> list:
    """Every breach of the three rules, as readable lines (empty if none)."""
    graph = import_graph(sources)
    out = []
    for mod, edges in sorted(graph.items()):
        try:
            lm = layer_of(mod)
        except KeyError:
            out.append(f"{mod}: in no layer (add it to LAYERS in tests/test_layers.py)")
            continue
        for tgt, line, in_func in edges:
            try:
                lt = layer_of(tgt)
            except KeyError:
                out.append(f"{mod}:{line} imports {tgt}, which is in no layer")
                continue
            if lt > lm:
                out.append(f"{mod}:{line} imports {tgt}: upward, from layer '{LAYERS[lm][0]}' to '{LAYERS[lt][0]}'")
            if in_func and (mod, tgt) not in FUNCTION_IMPORTS_ALLOWED:
                out.append(f"{mod}:{line} imports {tgt} inside a function (move it to the top of the module)")
    out = list(dict.fromkeys(out))  # one line per statement (``from m import a, b``)
    out.extend(f"import cycle: {' -> '.join(c)}" for c in cycles(graph))
    return out


def cycles(graph: dict) -> list:
    """One cycle per strongly connected part of the module graph that has one (iterative DFS)."""
    adj = {m: sorted({t for t, _, _ in e if t in graph}) for m, e in graph.items()}
    colour, found = {m: 0 for m in adj}, []
    for start in sorted(adj):
        if colour[start]:
            continue
        stack, path = [(start, iter(adj[start]))], [start]
        colour[start] = 1
        while stack:
            node, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                colour[node] = 2
                stack.pop()
                path.pop()
            elif colour[nxt] == 1:
                found.append(path[path.index(nxt) :] + [nxt])
            elif colour[nxt] == 0:
                colour[nxt] = 1
                stack.append((nxt, iter(adj[nxt])))
                path.append(nxt)
    return found


# ---------------------------------------------------------------------------------- the package


def test_layer_order_names_each_prefix_once():
    prefixes = [p for _, ps in LAYERS for p in ps]
    assert len(prefixes) == len(set(prefixes))
    assert len({name for name, _ in LAYERS}) == len(LAYERS)


def test_the_package_imports_form_a_dag_of_layers():
    found = violations(read_sources())
    assert not found, "layer rules broken:\n  " + "\n  ".join(found)


def test_every_module_is_checked():
    sources = read_sources()
    assert {"dslam", "dslam.io", "dslam.filter.scan", "dslam.learn.train", "dslam.cli"} <= set(sources)
    graph = import_graph(sources)
    # relative imports and ``from pkg import submodule`` resolve to the submodule
    assert any(t == "dslam.filter.core" for t, _, _ in graph["dslam.filter.observe"])
    assert any(t == "dslam.metrics" for t, _, _ in graph["dslam.pipeline.summary"])


# ------------------------------------------------------------------ the checker catches breaches


def _with(sources: dict, mod: str, code: str) -> dict:
    return dict(sources, **{mod: sources[mod] + "\n" + code + "\n"})


def test_an_injected_upward_import_is_caught():
    sources = read_sources()
    bad = _with(sources, "dslam.models.noise", "from dslam.learn.train import train")
    found = violations(bad)
    assert any("dslam.models.noise" in v and "upward" in v and "dslam.learn.train" in v for v in found), found


def test_an_upward_import_hidden_in_a_function_body_is_caught():
    sources = read_sources()
    bad = _with(sources, "dslam.filter.build", "def f():\n    from dslam.experiments import run\n    return run")
    found = violations(bad)
    assert any("dslam.filter.build" in v and "upward" in v for v in found), found
    assert any("dslam.filter.build" in v and "inside a function" in v for v in found), found


def test_an_injected_cycle_inside_one_layer_is_caught():
    sources = read_sources()
    # motion imports geometry; geometry importing motion closes a cycle in the models layer
    bad = _with(sources, "dslam.models.geometry", "import dslam.models.motion")
    found = violations(bad)
    assert any(
        v.startswith("import cycle") and "dslam.models.geometry" in v and "dslam.models.motion" in v for v in found
    ), found


def test_a_module_outside_every_layer_is_caught():
    assert layer_of("dslam.learn.cli") == [n for n, _ in LAYERS].index("cli")
    assert layer_of("dslam.learn.train") == [n for n, _ in LAYERS].index("learn")
    found = violations(dict(read_sources(), **{"dslam.stray": "import numpy\n"}))
    assert any(v.startswith("dslam.stray: in no layer") for v in found), found
