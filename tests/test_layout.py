"""The package reads as the pipeline: each stage imports only from itself and the stages before it."""
from __future__ import annotations

import ast
from pathlib import Path

import cnvae_suite

PACKAGE = Path(cnvae_suite.__file__).resolve().parent
# Shared helpers (one error type, atomic writes, process settings) sit below every stage.
STAGES = {"errors": 0, "io_utils": 0, "runtime": 0, "parallel": 0, "faults": 0, "portable_linalg": 0, "task_specs": 0, "controller_configs": 0, "objects": 1, "envs": 2, "data": 3,
          "world_model": 4, "policies": 5, "bench": 6, "cli": 7, "__main__": 7}
# bench/ by job: the trial engine, then reporting (which may run a trial for a video), then the experiments.
BENCH_STAGES = {"engine": 6.0, "report": 6.1, "experiments": 6.2}
MAX_BENCH_MODULE_LINES = 450


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path) -> set[str]:
    """Every cnvae_suite module imported anywhere in the file (function-level imports too)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("cnvae_suite"):
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name.startswith("cnvae_suite"))
    return found


def import_graph() -> dict[str, set[str]]:
    modules = {module_name(p): p for p in PACKAGE.rglob("*.py")}
    return {name: {m for m in imports_of(path) if m in modules and m != name} for name, path in modules.items()}


def stage(module: str) -> float | None:
    parts = module.split(".")
    if len(parts) > 2 and parts[1] == "bench":
        return BENCH_STAGES.get(parts[2])
    return STAGES.get(parts[1]) if len(parts) > 1 else None


def test_every_module_belongs_to_a_stage():
    unplaced = [m for m in import_graph() if m != "cnvae_suite" and stage(m) is None]
    assert not unplaced, f"modules outside the stage layout: {unplaced}"


def test_no_module_imports_from_a_later_stage():
    late = [(m, dep) for m, deps in import_graph().items() if m != "cnvae_suite"
            for dep in deps if dep != "cnvae_suite" and stage(dep) > stage(m)]
    assert not late, f"imports from a later stage: {late}"


def test_the_import_graph_has_no_cycle():
    graph = import_graph()
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(node: str, path: list[str]) -> bool:
        state[node] = 1
        for dep in sorted(graph[node]):
            if dep == "cnvae_suite" or any(p.startswith(dep + ".") for p in [node]):
                continue  # a package's __init__ importing its own modules is not a cycle
            if state.get(dep) == 1:
                cycle.extend(path[path.index(dep):] + [dep] if dep in path else [node, dep])
                return True
            if state.get(dep) is None and visit(dep, path + [dep]):
                return True
        state[node] = 2
        return False

    for node in sorted(graph):
        if state.get(node) is None and visit(node, [node]):
            break
    assert not cycle, f"import cycle: {' -> '.join(cycle)}"


def test_bench_is_split_by_job_and_no_module_is_long():
    bench = PACKAGE / "bench"
    loose = sorted(p.name for p in bench.glob("*.py") if p.name != "__init__.py")
    assert not loose, f"bench/ modules outside engine/, report/ and experiments/: {loose}"
    long = {str(p.relative_to(PACKAGE)): n for p in bench.rglob("*.py") if (n := len(p.read_text().splitlines())) > MAX_BENCH_MODULE_LINES}
    assert not long, f"bench modules over {MAX_BENCH_MODULE_LINES} lines: {long}"
