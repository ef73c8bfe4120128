"""Worker state lives in worker objects, and the benchmarks use the package's public names only.

bench/ keeps no module-level state that a run changes (a worker's settings, envs and method live in
its TrialWorker, engine/worker.py), and the scripts in benchmarks/ time and probe the package through
what it offers, so that a refactor of its insides cannot break them silently.
"""
from __future__ import annotations

import ast
import os
import sys
from pathlib import Path

import cnvae_suite
from cnvae_suite.bench.engine.manifest import TrialSpec, make_manifest
from cnvae_suite.bench.engine.runner import TrialPool, WorkerRecipe, run_trials
from cnvae_suite.bench.engine.store import TrialStore

TESTS_DIR = Path(__file__).resolve().parent
if str(TESTS_DIR) not in sys.path:  # spawned workers copy sys.path: they import ToyWorker from this module
    sys.path.insert(0, str(TESTS_DIR))
PACKAGE = Path(cnvae_suite.__file__).resolve().parent
BENCHMARKS = PACKAGE.parent / "benchmarks"
CONTAINER_CALLS = {"dict", "list", "set", "defaultdict", "OrderedDict", "deque", "Counter"}
MUTATORS = {"update", "clear", "append", "pop", "popitem", "setdefault", "extend", "insert", "remove", "add",
            "discard", "appendleft", "popleft", "extendleft"}
# Module-level containers that are no worker's state, with why.
NOT_WORKER_STATE = {
    ("engine/methods.py", "_REGISTRY"): "the methods a process knows (register_method), not what a run changes",
}


def _is_container(value: ast.expr | None) -> bool:
    """A dict, list or set display or comprehension, or a call that makes a container."""
    if isinstance(value, (ast.Dict, ast.List, ast.Set, ast.DictComp, ast.ListComp, ast.SetComp)):
        return True
    if isinstance(value, ast.Call):
        func = value.func
        return (func.id if isinstance(func, ast.Name) else getattr(func, "attr", None)) in CONTAINER_CALLS
    return False


def module_containers(tree: ast.Module) -> set[str]:
    """Names the module binds, at its top level, to a mutable container."""
    names = set()
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        if targets and _is_container(node.value):
            names.update(t.id for t in targets if isinstance(t, ast.Name))
    return names


def _mutated_name(node: ast.AST) -> str | None:
    """The name a statement or call changes in place: NAME[k] = / del NAME[k] / NAME[k] += / NAME.update(...)."""
    if isinstance(node, (ast.Assign, ast.AugAssign, ast.AnnAssign, ast.Delete)):
        targets = node.targets if isinstance(node, (ast.Assign, ast.Delete)) else [node.target]
        for target in targets:
            if isinstance(target, ast.Subscript) and isinstance(target.value, ast.Name):
                return target.value.id
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in MUTATORS:
        if isinstance(node.func.value, ast.Name):
            return node.func.value.id
    return None


def module_state_changes(path: Path, where: str) -> list[str]:
    """Where the module at `path` (named `where` relative to bench/) changes its own module-level containers,
    or rebinds a module-level name (`global`)."""
    tree = ast.parse(path.read_text())
    containers = {name for name in module_containers(tree) if (where, name) not in NOT_WORKER_STATE}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Global):
            found.append(f"{where}:{node.lineno} global {', '.join(node.names)}")
        name = _mutated_name(node)
        if name in containers:
            found.append(f"{where}:{node.lineno} changes {name}")
    return sorted(found)


def test_no_module_in_bench_keeps_worker_state_at_module_level():
    bench = PACKAGE / "bench"
    changes = [change for path in sorted(bench.rglob("*.py"))
               for change in module_state_changes(path, path.relative_to(bench).as_posix())]
    assert not changes, f"module-level state changed at run time (keep it in a worker object): {changes}"


def test_the_state_check_sees_a_module_cache():
    tree = ast.parse("_CACHE = {}\nSIZES = {'a': 1}\ndef init(s):\n    _CACHE.update(s=s)\n    SIZES.get('a')\n")
    assert module_containers(tree) == {"_CACHE", "SIZES"}
    assert [_mutated_name(node) for node in ast.walk(tree) if _mutated_name(node)] == ["_CACHE"]


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def private_uses(source: str) -> list[str]:
    """The package's private names a script uses: imported from a cnvae_suite module, or read as an
    attribute of a name bound to one."""
    tree = ast.parse(source)
    package_names: set[str] = set()
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "cnvae_suite":
                    package_names.add(alias.asname or "cnvae_suite")
                    found += [f"{node.lineno}: import {alias.name}" for part in alias.name.split(".") if _private(part)][:1]
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "cnvae_suite":
            package_names.update(alias.asname or alias.name for alias in node.names)
            private = _private(node.module.rsplit(".", 1)[-1]) or any(_private(p) for p in node.module.split("."))
            found += [f"{node.lineno}: from {node.module} import {alias.name}" for alias in node.names
                      if private or _private(alias.name)]
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr) and _root_name(node) in package_names:
            found.append(f"{node.lineno}: {ast.unparse(node)}")
    return sorted(found, key=lambda use: int(use.split(":")[0]))


def _root_name(node: ast.Attribute) -> str | None:
    value = node.value
    while isinstance(value, ast.Attribute):
        value = value.value
    return value.id if isinstance(value, ast.Name) else None


def test_the_benchmarks_use_public_names_of_the_package_only():
    scripts = sorted(BENCHMARKS.glob("*.py"))
    assert scripts, f"no scripts in {BENCHMARKS}"
    uses = {path.name: found for path in scripts if (found := private_uses(path.read_text()))}
    assert not uses, f"benchmarks use private names of the package (give them a public interface): {uses}"


def test_the_private_name_check_sees_imports_and_attributes():
    source = ("from cnvae_suite.bench.engine import trial as engine\nfrom cnvae_suite.parallel import _WORKER\n"
              "import cnvae_suite.bench.engine.runner\nengine._CACHE['envs']\ncnvae_suite.bench.engine.runner._describe\n"
              "engine.TrialSettings.__name__\nclass _Mine: pass\nx = _Mine()._own\n")
    assert private_uses(source) == ["2: from cnvae_suite.parallel import _WORKER", "4: engine._CACHE",
                                    "5: cnvae_suite.bench.engine.runner._describe"]


class ToyWorker:
    """A worker object (runner.WorkerRecipe) that counts its set-ups and tags its rows with them."""

    def __init__(self) -> None:
        self.setups, self.label = 0, None

    def configure(self, label: str) -> None:
        self.setups, self.label = self.setups + 1, label

    def run(self, spec: TrialSpec) -> dict:
        return {"success": True, "label": self.label, "setups": self.setups, "pid": os.getpid()}


def toy_manifest() -> list[TrialSpec]:
    return make_manifest([("positioning", "known", "mustard_bottle", "mustard_bottle", 6)], 0, lambda rng: (0.0, 0.0))


def setups_by_pid(rows: list[dict]) -> dict[int, int]:
    return {row["pid"]: row["setups"] for row in rows}


def test_a_worker_object_is_kept_and_configured_again_from_one_run_to_the_next(tmp_path):
    manifest = toy_manifest()
    with TrialPool("process", 2) as pool:
        first, second = (run_trials(name, manifest, WorkerRecipe(ToyWorker, (name,)), TrialStore(tmp_path / f"{name}.jsonl"),
                                    progress=False, pool=pool) for name in ("a", "b"))
        assert {row["label"] for row in second} == {"b"}
        shared = setups_by_pid(first).keys() & setups_by_pid(second).keys()
        assert shared and all(setups_by_pid(second)[pid] == setups_by_pid(first)[pid] + 1 for pid in shared)
    here = [run_trials(name, manifest, WorkerRecipe(ToyWorker, (name,)), TrialStore(tmp_path / f"here_{name}.jsonl"),
                       workers=1, progress=False) for name in ("a", "b")]
    assert setups_by_pid(here[0]).keys() == setups_by_pid(here[1]).keys() == {os.getpid()}
    assert setups_by_pid(here[1])[os.getpid()] == setups_by_pid(here[0])[os.getpid()] + 1
