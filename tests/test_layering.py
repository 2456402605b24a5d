"""The architecture's dependency lines, held by parsing imports (conventions.md, "layout").

layers (magicgnn.nn) -> torch / torch_geometric only; policies -> layers; the trainer
(magicgnn.rl) -> policies and the env *interface*, never a concrete simulator; envs/ -> numpy
(and their own optional simulators), never torch or magicgnn's learning code.
"""
import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def imported_modules(path: pathlib.Path, package: str) -> set[str]:
    """Absolute names of every module imported by ``path`` (relative imports resolved)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names.add(mod)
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


def test_envs_use_no_torch_and_no_learning_code():
    _check("envs", "magicgnn.envs", ["torch", "torch_geometric", "magicgnn"],
           allowed_exceptions=["magicgnn.envs"])


def test_layers_depend_on_torch_only():
    _check("magicgnn/nn", "magicgnn.nn",
           ["magicgnn.policies", "magicgnn.rl", "magicgnn.envs", "magicgnn.cli", "numpy.random"])


def test_policies_do_not_import_trainer_or_envs():
    _check("magicgnn/policies", "magicgnn.policies",
           ["magicgnn.rl", "magicgnn.envs", "magicgnn.cli"])


def test_trainer_never_imports_a_concrete_env():
    concrete = [f"magicgnn.envs.{p.stem}" for p in files("envs")
                if p.stem not in ("__init__", "base")]
    _check("magicgnn/rl", "magicgnn.rl", concrete + ["magicgnn.cli"])


def test_package_init_does_not_import_envs():
    assert "magicgnn.envs" not in imported_modules(ROOT / "magicgnn/__init__.py", "magicgnn")


@pytest.mark.parametrize("name", ["DiffGATConv", "DenseDiffGATConv", "Scheduler", "CommStack"])
def test_public_api(name):
    import magicgnn

    assert name in magicgnn.__all__ and hasattr(magicgnn, name)
