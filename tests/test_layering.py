"""The architecture's dependency lines, held by parsing imports (README, "Layout").

layers (magicgnn.nn) -> torch / torch_geometric only; policies -> layers; the trainer
(magicgnn.rl) -> policies and the env *interface*, never a concrete simulator; envs/ -> numpy
(and their own optional simulators), never torch or magicgnn's learning code.

One stated exception: torch-native simulators (VMAS) are adapted in ``magicgnn.integrations``
(torch + ``magicgnn.envs``, never the trainer, policies or layers; the model integrations
``torchrl.py`` / ``benchmarl.py`` there import the layers instead, never envs, trainer or policies), and ``envs/__init__.py``
may import ``magicgnn.integrations.vmas`` *inside a function* (the lazy entry points
``from_vmas`` / ``make("vmas:...")``), never at module level, so ``import magicgnn.envs`` still
loads no torch (``test_importing_envs_loads_no_torch`` checks that in a fresh interpreter).
"""
import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def imported_modules(path: pathlib.Path, package: str) -> set[str]:
    """Absolute names of every module imported by ``path`` (relative imports resolved)."""
    return _names(ast.parse(path.read_text(), filename=str(path)), package)


def lazy_imports(path: pathlib.Path, package: str) -> set[str]:
    """The modules ``path`` imports inside a function body (not when it is imported)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    inner = set()
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            body = ast.Module(body=fn.body, type_ignores=[])
            inner |= _names(body, package)
    return inner


def _names(tree, package: str) -> set[str]:
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                names.add(".".join(base + ([node.module] if node.module else [])))
            else:
                names.add(node.module or "")
    return names


def files(folder: str):
    return sorted((ROOT / folder).rglob("*.py"))


def _check(folder, package, forbidden, allowed_exceptions=()):
    bad = []
    for path in files(folder):
        for mod in imported_modules(path, package):
            if any(mod == f or mod.startswith(f + ".") for f in forbidden) and not any(
                mod == a or mod.startswith(a + ".") for a in allowed_exceptions
            ):
                bad.append(f"{path.relative_to(ROOT)} imports {mod}")
    assert not bad, "\n".join(bad)


# the one import out of envs/ that the layering allows, and only inside a function there
LAZY_ENTRY_POINTS = {"envs/__init__.py": {"magicgnn.integrations.vmas"}}


def test_envs_use_no_torch_and_no_learning_code():
    bad = []
    for path in files("envs"):
        rel = str(path.relative_to(ROOT))
        lazy = LAZY_ENTRY_POINTS.get(rel, set())
        for mod in imported_modules(path, "magicgnn.envs"):
            if mod in lazy:
                continue
            # (magicgnn._optional and magicgnn._checks: the standard-library helpers that name a
            # missing extra and check sizes, shared with the learning code)
            if any(mod == f or mod.startswith(f + ".") for f in ("torch", "torch_geometric", "magicgnn")) \
                    and not (mod == "magicgnn.envs" or mod.startswith("magicgnn.envs.")
                             or mod in ("magicgnn._optional", "magicgnn._checks")):
                bad.append(f"{rel} imports {mod}")
        eager = imported_modules(path, "magicgnn.envs") - lazy_imports(path, "magicgnn.envs")
        bad += [f"{rel} imports {mod} at module level (allowed inside a function only)"
                for mod in sorted(lazy & eager)]
    assert not bad, "\n".join(bad)


def test_the_lazy_entry_points_are_used():
    """The exception above is not stale: envs/__init__.py does import the VMAS adapter lazily."""
    for rel, mods in LAZY_ENTRY_POINTS.items():
        assert mods <= lazy_imports(ROOT / rel, "magicgnn.envs"), rel


# model integrations: the layers in another library's module interface (TorchRL, BenchMARL)
MODEL_INTEGRATIONS = ("torchrl.py", "benchmarl.py")


def test_integrations_depend_on_the_env_contract_only():
    bad = []
    for path in files("magicgnn/integrations"):
        forbidden = ["magicgnn.rl", "magicgnn.policies", "magicgnn.cli"]
        if path.name in MODEL_INTEGRATIONS:
            forbidden.append("magicgnn.envs")  # layers yes, envs no
        else:
            forbidden.append("magicgnn.nn")  # env adapters: the env contract only
        for mod in imported_modules(path, "magicgnn.integrations"):
            if any(mod == f or mod.startswith(f + ".") for f in forbidden):
                bad.append(f"{path.relative_to(ROOT)} imports {mod}")
    assert not bad, "\n".join(bad)


def test_importing_envs_loads_no_torch():
    import subprocess
    import sys

    code = ("import sys, magicgnn.envs; "
            "print(sorted(m for m in ('torch', 'vmas', 'magicgnn.integrations.vmas') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_layers_depend_on_torch_only():
    _check("magicgnn/nn", "magicgnn.nn",
           ["magicgnn.policies", "magicgnn.rl", "magicgnn.envs", "magicgnn.cli", "numpy.random"])


def test_policies_do_not_import_trainer_or_envs():
    _check("magicgnn/policies", "magicgnn.policies",
           ["magicgnn.rl", "magicgnn.envs", "magicgnn.cli"])


def test_trainer_never_imports_a_concrete_env():
    concrete = [f"magicgnn.envs.{p.stem}" for p in files("envs")
                if p.stem not in ("__init__", "base")]
    _check("magicgnn/rl", "magicgnn.rl", concrete + ["magicgnn.cli", "magicgnn.integrations"])


def test_package_init_does_not_import_envs():
    assert "magicgnn.envs" not in imported_modules(ROOT / "magicgnn/__init__.py", "magicgnn")


@pytest.mark.parametrize("name", ["DiffGATConv", "DenseDiffGATConv", "Scheduler", "SparseScheduler",
                                  "CommStack"])
def test_public_api(name):
    import magicgnn

    assert name in magicgnn.__all__ and hasattr(magicgnn, name)


def _imports_with_names(path: pathlib.Path, package: str) -> set[str]:
    """As :func:`imported_modules`, plus ``pkg.name`` for each ``from pkg import name`` (so
    ``from magicgnn import cli`` counts as importing ``magicgnn.cli``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names = _names(tree, package)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def test_experiments_and_examples_never_import_the_cli():
    """The command line parses arguments; what a script needs from it (loading a trained run,
    evaluating one, launching a training) is in ``magicgnn.runs``."""
    bad = [f"{path.relative_to(ROOT)} imports {mod}"
           for folder in ("experiments", "examples") for path in files(folder)
           for mod in _imports_with_names(path, folder)
           if mod == "magicgnn.cli" or mod.startswith("magicgnn.cli.")]
    assert not bad, "\n".join(bad)


def test_runs_sit_between_the_cli_and_the_trainer():
    """``magicgnn.runs`` never imports the command line, and the trainer never imports
    ``magicgnn.runs`` (its deprecated aliases of moved names resolve them only when read, in a
    module ``__getattr__``, through ``importlib``)."""
    _check("magicgnn/runs", "magicgnn.runs", ["magicgnn.cli"])
    _check("magicgnn/rl", "magicgnn.rl", ["magicgnn.runs"])


# the size rule: the command line stays a parser, and no function outgrows one screen
CLI_MAX_LINES = 300
FUNCTION_MAX_LINES = 60
SIZE_CHECKED = ("magicgnn", "envs")


def _function_lengths(path: pathlib.Path):
    """``(name, lines)`` of every function in ``path``, its docstring left out."""
    tree = ast.parse(path.read_text(), filename=str(path))
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            body = fn.body
            if body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant) \
                    and isinstance(body[0].value.value, str):
                body = body[1:]
            if body:
                yield fn.name, body[-1].end_lineno - body[0].lineno + 1


def test_the_cli_is_short_and_no_function_is_over_60_lines():
    assert len((ROOT / "magicgnn/cli.py").read_text().splitlines()) <= CLI_MAX_LINES
    paths = []
    for item in SIZE_CHECKED:
        p = ROOT / item
        paths += [p] if p.is_file() else sorted(p.rglob("*.py"))
    long = [f"{path.relative_to(ROOT)}:{name} has {n} lines" for path in paths
            for name, n in _function_lengths(path) if n > FUNCTION_MAX_LINES]
    assert not long, "\n".join(long)
