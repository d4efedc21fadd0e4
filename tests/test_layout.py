"""The layout of the code (docs/design.md, "Layout"), drawn from its own imports: every import,
at module level, inside a function or for type checking only, runs down the layers, never up
and never in a circle; advirl never imports its Hydra plugins; the core never imports Hydra,
OmegaConf or MLflow; and the app keeps no cache at module level."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Bottom to top. A module may import its own layer's modules and those of the layers below.
LAYERS = {
    "leaves": [
        "advirl",
        "advirl.errors",
        "advirl.memo",
        "advirl.processes",
        "advirl.cancel",
        "advirl.provenance",
        "advirl.folders",
        "advirl.checks",
        "advirl.adapters",
    ],
    "core": ["advirl.mdp", "advirl.envs", "advirl.planning", "advirl.data", "advirl.sensitivity"],
    "stages": ["advirl.learners", "advirl.evaluation", "advirl.defences", "advirl.attackers", "advirl.detection"],
    "point": ["advirl.experiment", "advirl.snapshot", "advirl.plots"],
    "tracking": ["advirl.tracking", "advirl.run_store", "advirl.sweep"],
    "reports": ["advirl.report"],
    "app": [
        "advirl.config",
        "advirl.targets",
        "advirl.cache",
        "advirl.stages",
        "advirl.points",
        "advirl.records",
        "advirl.app",
    ],
    "sweeps": [
        "advirl.tasks",
        "advirl.launching",
        "advirl.workers",
        "advirl.clusters",
        "advirl.progress",
        "advirl.callbacks",
        "advirl.__main__",
    ],
    "plugins": ["hydra_plugins"],
}
#: Layers that are numpy in, numpy out: no Hydra, OmegaConf or MLflow (the adapters excepted).
PURE = ("core", "stages", "point")
FRAMEWORKS = ("hydra", "omegaconf", "mlflow")
#: The app's modules, which compute and record points: no cache at module level (one is passed in).
APP = ("advirl.app", "advirl.stages", "advirl.points", "advirl.records")


def modules() -> dict[str, Path]:
    found = {}
    for path in sorted([*(ROOT / "advirl").rglob("*.py"), *(ROOT / "hydra_plugins").rglob("*.py")]):
        name = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        found[name] = path
    return found


MODULES = modules()


def imported(name: str) -> set[str]:
    """Every module ``name`` imports, anywhere in it, resolved to the longest known module
    (or, outside the project, to its top-level package)."""
    path = MODULES[name]
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            targets = [f"{base}.{alias.name}" for alias in node.names] + [base]
        else:
            continue
        for target in targets:
            while target not in MODULES and "." in target:
                target = target.rpartition(".")[0]
            found.add(target)
    found.discard(name)
    return found


def layer_of(name: str) -> int:
    """The layer of a module: that of the longest entry of :data:`LAYERS` naming it or a
    package above it (the root package ``advirl`` names itself alone)."""
    matches = [
        (len(entry), i)
        for i, members in enumerate(LAYERS.values())
        for entry in members
        if name == entry or (name.startswith(entry + ".") and entry != "advirl")
    ]
    assert matches, f"{name} is in no layer: add it to LAYERS and to docs/design.md"
    return max(matches)[1]


GRAPH = {name: {t for t in imported(name) if t in MODULES} for name in MODULES}


def test_every_module_has_a_layer():
    for name in MODULES:
        layer_of(name)


def test_imports_run_down_the_layers():
    upward = [
        f"{name} ({list(LAYERS)[layer_of(name)]}) imports {target} ({list(LAYERS)[layer_of(target)]})"
        for name, targets in GRAPH.items()
        for target in targets
        if layer_of(target) > layer_of(name)
    ]
    assert not upward, "\n".join(upward)


def test_there_is_no_import_circle():
    # Tarjan's strongly connected components: any of two or more modules is a circle.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in GRAPH[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while (w := stack.pop()) != v:
                component.append(w)
            if component:
                circles.append(sorted([v, *component]))

    for name in MODULES:
        if name not in index:
            visit(name)
    assert not circles


def test_a_circle_would_be_found():
    GRAPH["advirl.mdp"].add("advirl.planning")  # planning imports mdp: now a circle
    try:
        with pytest.raises(AssertionError):
            test_there_is_no_import_circle()
    finally:
        GRAPH["advirl.mdp"].discard("advirl.planning")


def test_advirl_never_imports_its_plugins():
    assert not [name for name in MODULES if name.startswith("advirl") and "hydra_plugins" in imported(name)]


@pytest.mark.parametrize("layer", PURE)
def test_the_core_knows_no_hydra_omegaconf_or_mlflow(layer):
    names = [n for n in MODULES if list(LAYERS)[layer_of(n)] == layer]
    assert names
    assert not {n: sorted(imported(n) & set(FRAMEWORKS)) for n in names if imported(n) & set(FRAMEWORKS)}


def module_caches(source: str) -> list[str]:
    """What a module's source keeps at module level that can change: mutable displays,
    containers and caches built by a call, memoised functions, and ``global`` statements."""
    tree = ast.parse(source)
    found = []
    for node in tree.body:
        value = node.value if isinstance(node, (ast.Assign, ast.AnnAssign)) else None
        if isinstance(value, (ast.Dict, ast.List, ast.Set, ast.DictComp, ast.ListComp, ast.SetComp)):
            found.append(f"line {node.lineno}: a mutable {type(value).__name__}")
        elif isinstance(value, ast.Call) and ast.unparse(value.func) not in ("str", "logging.getLogger"):
            found.append(f"line {node.lineno}: {ast.unparse(value)[:60]}")
        elif isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            found += [f"line {d.lineno}: @{ast.unparse(d)}" for d in node.decorator_list if "cache" in ast.unparse(d)]
    found += [f"line {n.lineno}: global" for n in ast.walk(tree) if isinstance(n, ast.Global)]
    return found


@pytest.mark.parametrize("name", APP)
def test_the_app_keeps_no_cache_at_module_level(name):
    assert module_caches(MODULES[name].read_text()) == []


def test_a_module_level_cache_would_be_found():
    source = """
import functools
import logging
LIMIT = 3
NAMES = ("a", "b")
CONF_DIR = str(LIMIT)
log = logging.getLogger(__name__)
_SEEN = {}
_STAGES = BoundedCache(2)
@functools.cache
def f(): pass
def g():
    global LIMIT
"""
    assert module_caches(source) == [
        "line 8: a mutable Dict",
        "line 9: BoundedCache(2)",
        "line 10: @functools.cache",
        "line 13: global",
    ]
