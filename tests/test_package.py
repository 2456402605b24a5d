"""``import magicgnn`` is cheap and its subpackages load on first use (PEP 562).

Each check runs in a fresh interpreter: this test session has long imported torch.
"""
import os
import subprocess
import sys

import pytest

ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def run(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_import_magicgnn_and_the_cli_parser_do_not_import_torch():
    code = ("import sys, magicgnn, magicgnn.cli; magicgnn.cli.build_parser(); "
            "print(sorted(m for m in ('torch', 'numpy', 'magicgnn.envs') if m in sys.modules))")
    assert run(code).strip() == "[]"


def test_help_does_not_import_torch():
    code = ("import sys, contextlib, io, magicgnn.cli\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try: magicgnn.cli.main(['--help'])\n"
            "    except SystemExit: pass\n"
            "print('torch' in sys.modules)")
    assert run(code).strip() == "False"


@pytest.mark.parametrize("expr", [
    "magicgnn.policies.make('no_comm', 4, 3).num_actions",
    "magicgnn.envs.make('predator_prey', num_envs=2).num_envs",
    "magicgnn.rl.TrainConfig().num_envs",
    "magicgnn.nn.CommStack.__name__",
])
def test_subpackages_are_attributes_of_the_package(expr):
    assert run(f"import magicgnn; print({expr})").strip()


def test_layers_import_from_the_package_and_unknown_names_raise():
    run("from magicgnn import DiffGATConv, Scheduler, CommStack, __version__\n"
        "import magicgnn\n"
        "assert 'DiffGATConv' in dir(magicgnn)\n"
        "try:\n    magicgnn.no_such_thing\nexcept AttributeError: pass\n"
        "else: raise SystemExit('no AttributeError')")


def test_every_source_file_compiles_without_syntax_warnings():
    """An invalid escape such as ``\\B`` in a docstring's math (a ``SyntaxWarning`` since Python
    3.12, a ``DeprecationWarning`` before): compile every tracked ``.py`` file with warnings as
    errors."""
    import pathlib
    import subprocess
    import warnings

    root = pathlib.Path(__file__).resolve().parents[1]
    listed = subprocess.run(["git", "ls-files", "*.py"], cwd=root, capture_output=True, text=True)
    files = [root / f for f in listed.stdout.split()] if listed.returncode == 0 else \
        [p for p in root.rglob("*.py") if ".venv" not in p.parts]
    assert len(files) > 50
    bad = []
    for path in files:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            try:
                compile(path.read_text(encoding="utf-8"), str(path), "exec")
            except (SyntaxError, SyntaxWarning, DeprecationWarning) as err:
                bad.append(f"{path.relative_to(root)}: {err}")
    assert not bad, "\n".join(bad)


def test_every_subpackage_is_listed_for_the_wheel():
    """pyproject's explicit ``packages`` list is what the wheel ships: a subpackage missing there
    works from the repository and fails for every user who installs the wheel."""
    import pathlib
    import tomllib
    root = pathlib.Path(__file__).resolve().parent.parent
    setup = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    where = {name: root / path for name, path in setup["package-dir"].items()}
    found = set()
    for name, path in where.items():
        for init in path.rglob("__init__.py"):
            rel = init.parent.relative_to(path)
            found.add(".".join((name, *rel.parts)) if rel.parts else name)
    missing = sorted(found - set(setup["packages"]))
    assert not missing, f"add to pyproject.toml [tool.setuptools] packages: {missing}"
