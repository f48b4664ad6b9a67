"""The package's modules import each other without circles, and at module top.

Every `import` / `from ... import` of a package module, at the top of a module or inside a function,
is an edge of the graph; a cycle fails the test with its path. Inside functions only imports of the
optional or heavy third-party libraries listed in FUNCTION_LEVEL are allowed, each for its reason.
"""

import ast
import os
import subprocess
import sys
from pathlib import Path

PACKAGE = "uavbs_marl"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE

# Function-level imports that stay, and why (none of them is of a package module).
FUNCTION_LEVEL = {
    "matplotlib": "drawing only: the compiled core and the CLIs load without it until a figure is made",
    "torch": "checkpoint.py and registry.cuda_available: a table's run and its checkpoint go without importing torch",
    "gymnasium": "envs/__init__: the Gymnasium registration, without loading gymnasium for the core",
    "numba": "_numba_cache configures numba's cache directory when called, before any compiled function",
    "benchmarks": "reporting/sections.py: the benchmarks package lives beside the package, not in it (not installed)",
    "ray": "distributed.py and tune.py: Ray is an optional extra, imported where a Ray backend or search runs",
    "optuna": "tune.py: the search's sampler, in the ray extra with Ray Tune",
    "psutil": "distributed.py: Ray's own copy (on sys.path once ray is imported), to end a failed local start's processes",
    "tensorboard": "loggers.py: TensorBoard is the optional log extra, imported where a run logs to it",
    "minari": "offline.py: Minari is the optional `offline` extra, imported where a dataset is written or read",
    # integrations/benchmarl.py imports them at its top inside a try: BenchMARL lives in its own venv (torchrl 0.11),
    # and without it the module still loads, to say so
    "benchmarl": "integrations/benchmarl.py: BenchMARL's own venv (.venv-benchmarl) only",
    "tensordict": "integrations/benchmarl.py: the tensordict of BenchMARL's torchrl",
    "torchrl": "integrations/benchmarl.py: BenchMARL's torchrl 0.11",
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def _resolve(current: str, is_package: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = current.split(".") if is_package else current.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports(name: str, path: Path, known: dict[str, Path]):
    """(target module, line, inside a function) for every import in the module."""
    tree = ast.parse(path.read_text(), str(path))
    top = {id(n) for n in tree.body}
    is_package = path.name == "__init__.py"
    for node in ast.walk(tree):
        nested = id(node) not in top
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno, nested
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(name, is_package, node)
            submodules = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in known]
            # `from . import checkpoint` depends on the submodule, not on what the package's __init__ holds
            if len(submodules) < len(node.names):
                yield target, node.lineno, nested
            for sub in submodules:
                yield sub, node.lineno, nested


def graph() -> dict[str, set[str]]:
    known = modules()
    edges = {name: set() for name in known}
    for name, path in known.items():
        for target, _, _ in imports(name, path, known):
            if target in known and target != name:
                edges[name].add(target)
    return edges


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(n):
        state[n] = 1
        path.append(n)
        for m in sorted(edges[n]):
            if state.get(m) == 1:
                return path[path.index(m):] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        path.pop()
        state[n] = 2
        return None

    for n in sorted(edges):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def test_no_import_cycle_among_the_package_modules():
    cycle = find_cycle(graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_cycle_finder_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_the_graph_sees_relative_imports_and_submodules():
    edges = graph()
    assert "uavbs_marl.agents.registry" in edges["uavbs_marl.config"]  # from .agents import registry
    assert "uavbs_marl.validation" in edges["uavbs_marl.agents.dqn"]  # from ..validation import ...
    assert "uavbs_marl.resources" in edges["uavbs_marl.envs.world"]


def test_function_level_imports_are_only_of_optional_heavy_libraries():
    known = modules()
    bad = []
    for name, path in known.items():
        for target, line, nested in imports(name, path, known):
            if not nested:
                continue
            if target == PACKAGE or target.startswith(PACKAGE + ".") or target.split(".")[0] not in FUNCTION_LEVEL:
                bad.append(f"{path.relative_to(ROOT.parent)}:{line}: {target}")
    assert not bad, "imports inside functions (move them to the module's top): " + ", ".join(bad)


# The layers of docs/layout.md, lowest first: a module imports only from its own layer or lower ones.
LAYERS = (
    ("validation", "resources", "checkpoint", "rundir", "_version", "_numba_cache", "machine", "orphan"),
    ("envs",),
    ("agents", "references"),
    ("config",),
    ("experiment", "plots", "loggers", "offline"),  # the library layer: the one way a run happens, its figures, loggers and datasets
    ("plans",),  # what a sweep runs, as data
    ("executor", "distributed"),  # running the runs, on a backend
    ("reporting",),  # reading finished runs and archives, and writing the pages' tables
    ("cli", "integrations"),
    # the programs' old paths (`python -m uavbs_marl.train`), each the module of the same name in cli/
    ("train", "evaluate", "reference", "maps", "generalise", "sweep", "tune", "report", "archive", "docs", "sweep_plan",
     "dataset"),
)


def layer(module: str) -> int | None:
    """The layer of a package module (None: the package itself, which exports from every layer)."""
    parts = module.split(".")[1:]
    if not parts:
        return None
    for i, names in enumerate(LAYERS):
        if parts[0] in names:
            return i
    raise AssertionError(f"{module} is in no layer of LAYERS (docs/layout.md): place it")


def test_no_lower_layer_imports_a_higher_one():
    bad = []
    for name, targets in graph().items():
        for target in targets:
            low, high = layer(name), layer(target)
            if low is not None and (high is None or high > low):
                bad.append(f"{name} (layer {low}) imports {target} (layer {high})")
    assert not bad, "; ".join(sorted(bad))


def test_learners_and_references_stay_apart():
    """agents/ and references/ share a layer over envs/: neither may import the other."""
    def top(module: str) -> str:
        return (module.split(".") + [""])[1]

    bad = [f"{n} -> {t}" for n, ts in graph().items() for t in ts if {top(n), top(t)} == {"agents", "references"}]
    assert not bad, ", ".join(bad)


def private_uses(name: str, path: Path, known: dict[str, Path]):
    """(line, text) for every use of another package module's private name (`_x`): `from m import _x`, or
    `m._x` where m is a package module imported by name (dunder names are not private)."""
    tree = ast.parse(path.read_text(), str(path))
    is_package = path.name == "__init__.py"
    aliases: dict[str, str] = {}  # a local name bound to a package module
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            target = _resolve(name, is_package, node)
            for a in node.names:
                if f"{target}.{a.name}" in known:
                    aliases[a.asname or a.name] = f"{target}.{a.name}"
                elif target in known and target != name and a.name.startswith("_") and not a.name.startswith("__"):
                    yield node.lineno, f"from {target} import {a.name}"
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name in known and a.asname:
                    aliases[a.asname] = a.name
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases
                and node.attr.startswith("_") and not node.attr.startswith("__") and aliases[node.value.id] != name):
            yield node.lineno, f"{aliases[node.value.id]}.{node.attr}"


def test_no_module_uses_a_private_name_of_another():
    known = modules()
    bad = [f"{path.relative_to(ROOT.parent)}:{line}: {text}"
           for name, path in known.items() for line, text in private_uses(name, path, known)]
    assert not bad, "private names used across modules (make them public, or move the code): " + ", ".join(bad)


def test_the_private_name_finder_sees_both_forms(tmp_path):
    pkg = tmp_path / PACKAGE
    pkg.mkdir()
    (pkg / "a.py").write_text("_hidden = 1\n")
    (pkg / "b.py").write_text("from .a import _hidden\nfrom . import a\nx = a._hidden + a.__name__.__len__()\n")
    known = {"uavbs_marl.a": pkg / "a.py", "uavbs_marl.b": pkg / "b.py"}
    assert sorted(t for _, t in private_uses("uavbs_marl.b", pkg / "b.py", known)) == [
        "from uavbs_marl.a import _hidden", "uavbs_marl.a._hidden"]


TORCH_FREE = """
import sys
from pathlib import Path
import uavbs_marl.docs, uavbs_marl.evaluate, uavbs_marl.plots, uavbs_marl.reference, uavbs_marl.report
import uavbs_marl.sweep, uavbs_marl.tune
from uavbs_marl.evaluate import main as evaluate
from uavbs_marl.train import main as train
out = Path(sys.argv[1])
assert train(["--config", "configs/paper_n1.toml", "--agent", "tabular", "--episodes", "16", "--out", str(out),
              "--quiet"]) == 0
assert evaluate([str(out), "--episodes", "4"]) == 0
print("torch" in sys.modules)
"""


def test_a_tables_run_and_the_tools_start_without_torch(tmp_path):
    """torch takes 1.7 s to import here: the CLIs, a table's training and its evaluation never load it (the
    registry imports a torch learner's module when one is built; the hyperparameters are in agents/hyperparams.py)."""
    proc = subprocess.run([sys.executable, "-c", TORCH_FREE, str(tmp_path / "run")], cwd=ROOT.parent,
                          capture_output=True, text=True, env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip().splitlines()[-1] == "False"
