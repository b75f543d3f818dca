"""The package's import structure: no import cycles, no private names across packages, and a
command line that starts without the numerical libraries.

The graph is read from the source with `ast` (nothing is imported): a node per module of
vbi_bayes (a package is its ``__init__``), an edge per import of another vbi_bayes module,
at module level or inside a function, relative or absolute. ``from PKG import NAME`` imports
PKG's ``__init__`` and, where NAME is a submodule of PKG, that submodule too; importing
``A.B.C`` also runs the ``__init__`` of A.B (unless the importer is inside A.B: then it is
already running). An import under ``if TYPE_CHECKING:`` never runs and is no edge.

Cycles are refused through function-level imports too: a function-level import that closes a
cycle only moves the cycle's failure from import time to the first call of that function. The
one way to accept one is an entry in `ALLOWED_FUNCTION_LEVEL_EDGES`, which must say why.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = "vbi_bayes"

#: (importer, imported) function-level edges allowed to close a cycle, each with its reason.
#: Keep it empty: every entry is a cycle that the code should not have.
ALLOWED_FUNCTION_LEVEL_EDGES: dict[tuple[str, str], str] = {}

#: Libraries that `vbi-bayes --version`, `--help` and `import vbi_bayes` must not load.
NUMERICAL_LIBRARIES = (
    "numpy", "scipy", "numba", "xarray", "arviz", "matplotlib", "emcee", "h5py", "dask",
)  # fmt: skip


@dataclass(frozen=True)
class Import:
    importer: str
    imported: str
    names: tuple[str, ...]  # the names of a `from X import a, b` (empty for `import X`)
    line: int
    function_level: bool


def module_files() -> dict[str, Path]:
    """Module name -> its file, for every module of the package."""
    out = {}
    for path in sorted((ROOT / PACKAGE).rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _import_nodes(node: ast.AST, in_function: bool = False):
    """(import node, inside a function?) for every import that runs, in source order."""
    for child in ast.iter_child_nodes(node):
        if isinstance(child, ast.Import | ast.ImportFrom):
            yield child, in_function
        elif isinstance(child, ast.If) and _is_type_checking(child.test):
            for other in child.orelse:  # the `else:` of `if TYPE_CHECKING:` does run
                yield from _import_nodes(ast.Module(body=[other], type_ignores=[]), in_function)
        else:
            inside = in_function or isinstance(
                child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda
            )
            yield from _import_nodes(child, inside)


def imports_of(name: str, path: Path) -> list[Import]:
    """Every import of a vbi_bayes module by module ``name`` (relative ones resolved)."""
    is_package = path.name == "__init__.py"
    here = name if is_package else name.rpartition(".")[0]
    out = []
    for node, in_function in _import_nodes(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                out.append(Import(name, alias.name, (), node.lineno, in_function))
            continue
        if node.level:
            base = here.split(".")
            base = base[: len(base) - (node.level - 1)]
            target = ".".join(base + ([node.module] if node.module else []))
        else:
            target = node.module or ""
        names = tuple(alias.name for alias in node.names)
        out.append(Import(name, target, names, node.lineno, in_function))
    return [i for i in out if i.imported == PACKAGE or i.imported.startswith(PACKAGE + ".")]


def _packages_run_first(importer: str, target: str) -> list[str]:
    """The packages whose ``__init__`` runs when ``importer`` imports ``target``: the
    target's enclosing packages, except those that enclose the importer too (they are
    already being imported when the importer runs)."""
    parts = target.split(".")
    enclosing = [".".join(parts[:k]) for k in range(1, len(parts))]
    return [p for p in enclosing if not importer.startswith(p + ".")]


def edges(modules: dict[str, Path]) -> dict[tuple[str, str], Import]:
    """(importer, imported module) -> the first import that makes the edge; an edge made
    at module level anywhere in the importer is a module-level edge."""
    out: dict[tuple[str, str], Import] = {}
    for name, path in modules.items():
        for imp in imports_of(name, path):
            targets = [imp.imported] + [
                f"{imp.imported}.{n}" for n in imp.names if f"{imp.imported}.{n}" in modules
            ]
            targets += _packages_run_first(name, imp.imported)
            for target in targets:
                assert target in modules, f"{path}:{imp.line}: imports {target}: no such module"
                if target == name:
                    continue
                known = out.get((name, target))
                if known is None or (known.function_level and not imp.function_level):
                    out[(name, target)] = imp
    return out


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as [a, b, ..., a], or None (depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def _describe(cycle: list[str], found: dict[tuple[str, str], Import]) -> str:
    steps = []
    for a, b in zip(cycle, cycle[1:], strict=False):
        imp = found[(a, b)]
        where = "in a function" if imp.function_level else "module level"
        steps.append(f"  {a} -> {b} (line {imp.line}, {where})")
    return "\n".join(steps)


def _graph(found, keep) -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for (a, b), imp in found.items():
        if keep(a, b, imp):
            graph.setdefault(a, set()).add(b)
    return graph


@pytest.fixture(scope="module")
def graph_edges():
    return edges(module_files())


def test_the_walk_sees_the_package(graph_edges):
    """The walk finds the modules, relative and function-level imports, and submodules
    imported by ``from PKG import NAME`` (else the cycle tests would pass on nothing)."""
    modules = module_files()
    assert {"vbi_bayes", "vbi_bayes.api", "vbi_bayes.cli", "vbi_bayes.cli.base"} <= set(modules)
    assert len(graph_edges) > 100
    assert any(imp.function_level for imp in graph_edges.values())
    assert any(not imp.function_level for imp in graph_edges.values())
    # `from vbi_bayes.noise import banded`-style imports resolve to the submodule
    assert any(imp.names and b != imp.imported for (_, b), imp in graph_edges.items())


def test_importing_a_submodule_runs_the_packages_around_it():
    run = _packages_run_first
    assert run("vbi_bayes.posterior.tree", "vbi_bayes.samplers.registry") == ["vbi_bayes.samplers"]
    assert run("vbi_bayes.samplers.grid", "vbi_bayes.samplers.base") == []
    assert run("vbi_bayes.api", "vbi_bayes.samplers.emcee.moves") == [
        "vbi_bayes.samplers", "vbi_bayes.samplers.emcee",
    ]  # fmt: skip


def test_find_cycle_names_the_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}}) is None


def test_no_import_cycle_at_module_level(graph_edges):
    cycle = find_cycle(_graph(graph_edges, lambda a, b, imp: not imp.function_level))
    assert cycle is None, "import cycle at module level:\n" + _describe(cycle, graph_edges)


def test_no_import_cycle_counting_function_level_imports(graph_edges):
    """Function-level imports keep start-up cheap; they must not hide a cycle."""
    for edge, why in ALLOWED_FUNCTION_LEVEL_EDGES.items():
        assert why.strip(), f"{edge}: an allowed edge needs its reason"
        assert edge in graph_edges and graph_edges[edge].function_level, (
            f"{edge}: allowed, but no such function-level import (remove it from the list)"
        )
    cycle = find_cycle(
        _graph(graph_edges, lambda a, b, imp: (a, b) not in ALLOWED_FUNCTION_LEVEL_EDGES)
    )
    assert cycle is None, "import cycle (function-level imports counted):\n" + _describe(
        cycle, graph_edges
    )


def _top_package(module: str) -> str:
    """vbi_bayes.X.Y -> X (a top-level module such as vbi_bayes.api is its own package)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def test_no_private_name_imported_across_packages():
    bad = []
    for name, path in module_files().items():
        for imp in imports_of(name, path):
            if _top_package(imp.imported) == _top_package(name):
                continue
            private = [p for p in imp.imported.split(".") if _private(p)]
            private += [n for n in imp.names if _private(n)]
            if private:
                bad.append(f"{path.relative_to(ROOT)}:{imp.line}: {', '.join(private)} "
                           f"from {imp.imported}")  # fmt: skip
    assert not bad, "private names imported from another package:\n" + "\n".join(bad)


# --------------------------------------------------------------------------- start-up


def _run(code: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            cwd=ROOT, env=env, timeout=120)  # fmt: skip
    assert result.returncode == 0, result.stderr
    return result


def _loaded_after(code: str) -> list[str]:
    """The numerical libraries in sys.modules after ``code`` ran in a fresh interpreter."""
    listed = f"','.join(m for m in {NUMERICAL_LIBRARIES!r} if m in sys.modules)"
    result = _run(f"{code}\nimport sys\nprint('loaded:' + {listed})")
    last = result.stdout.splitlines()[-1]
    assert last.startswith("loaded:"), result.stdout
    return [m for m in last.removeprefix("loaded:").split(",") if m]


def _cli(argv: list[str], expect: int = 0) -> str:
    """Code that runs ``vbi-bayes ARGV`` and checks its exit code, whether `main` returns it
    or raises SystemExit (as argparse does for --version and --help)."""
    return (
        "from vbi_bayes.cli import main\n"
        "try:\n"
        f"    code = main({argv!r})\n"
        "except SystemExit as exc:\n"
        "    code = exc.code\n"
        f"assert code == {expect}, code\n"
    )


@pytest.mark.parametrize("argv", [["--version"], ["--help"], ["simulate", "--help"]])
def test_the_command_line_starts_without_the_numerical_libraries(argv):
    """A command imports what it uses when it runs. (``sample --help`` and ``study --help``
    list the registered samplers, so they load the sampler registry.)"""
    assert _loaded_after(_cli(argv)) == []


def test_the_command_line_runs_blas_on_one_thread_unless_told():
    """`main` sets the BLAS pools to one thread before any numerical import (the package's own
    threads run the sets side by side); a value the user set stands."""
    code = (
        "import os\n"
        + _cli(["--version"])
        + (
            "import numpy, sys\n"
            "print('env:' + ','.join(os.environ.get(n, '-') for n in "
            "('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')))\n"
        )
    )
    env = {k: v for k, v in os.environ.items() if k not in
           ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}  # fmt: skip
    for given, expected in (({}, "env:1,1,1"), ({"OMP_NUM_THREADS": "2"}, "env:1,2,1")):
        result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                cwd=ROOT, env={**env, **given, "PYTHONPATH": str(ROOT)},
                                timeout=120)  # fmt: skip
        assert result.returncode == 0, result.stderr
        assert result.stdout.splitlines()[-1] == expected


def test_a_usage_error_needs_no_numerical_library_either():
    assert _loaded_after(_cli(["simulate"], expect=2)) == []


def test_sample_help_lists_the_registered_samplers():
    """The lazy choices are read when the help is shown."""
    out = _run(_cli(["sample", "--help"])).stdout
    assert "one of: auto, emcee, mcmc, pt, dynesty, grid, importance" in " ".join(out.split())


def test_import_vbi_bayes_loads_no_numerical_library():
    code = "import vbi_bayes as vb\nassert set(vb.__all__) <= set(dir(vb)), dir(vb)\n"
    assert _loaded_after(code) == []
    # the API functions are plain functions; getting one imports nothing numerical either
    code += "import types\nassert all(isinstance(getattr(vb, n), types.FunctionType)"
    code += " for n in vb.__all__ if n != '__version__')\n"
    assert _loaded_after(code) == []


def test_the_cli_knows_the_built_in_names_without_importing_the_registries():
    """`--sampler` and `--noise-model` are checked against built-in names while no registry is
    imported (a flag's check must not load numpy); those names are the registries' own, and a
    name registered by the user's code (which imported the registry) is offered too."""
    from vbi_bayes.cli import base
    from vbi_bayes.noise import NOISE_MODELS
    from vbi_bayes.samplers import SAMPLERS, register, unregister

    assert base.BUILT_IN_SAMPLERS == tuple(SAMPLERS)
    assert base.BUILT_IN_NOISE_MODELS == tuple(NOISE_MODELS)

    class Toy:
        name = "toy-cli-check"

    register(Toy())  # type: ignore[arg-type]
    try:
        assert "toy-cli-check" in base.SAMPLER_CHOICES
    finally:
        unregister("toy-cli-check")
    code = (
        "import sys\n"
        "from vbi_bayes.cli.base import SAMPLER_CHOICES, NOISE_MODEL_CHOICES\n"
        "assert 'grid' in SAMPLER_CHOICES and 'ar1' in NOISE_MODEL_CHOICES\n"
        "assert 'bogus' not in SAMPLER_CHOICES\n"
        "print(sorted(m for m in ('numpy', 'scipy', 'numba') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)  # fmt: skip
    assert out.stdout.strip() == "[]"
