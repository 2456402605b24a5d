"""The Sphinx site (docs/conf.py): it builds with -W (nitpicky), and its API reference covers
every public name, i.e. each name in ``__all__`` of the packages and of their submodules that
declare one appears in the built inventory (objects.inv).

One build into a temporary folder for the file (about 25 s on two cores); skipped with a reason
when the docs extra is not installed (``pip install "torch==2.13.0" -e ".[test,docs]"``).
"""
from __future__ import annotations

import importlib
import pkgutil
import warnings
import zlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("magicgnn.nn", "magicgnn.policies", "magicgnn.rl", "magicgnn.runs", "magicgnn.envs",
            "magicgnn.integrations")


def _missing_docs_extra() -> str | None:
    for module in ("sphinx", "myst_parser", "furo", "mathjax"):
        try:
            importlib.import_module(module)
        except ImportError:
            return module
    return None


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    missing = _missing_docs_extra()
    if missing:
        pytest.skip(f"the docs extra is not installed ({missing} missing): "
                    f'pip install "torch==2.13.0" -e ".[test,docs]"')
    from sphinx.cmd.build import build_main

    from magicgnn.nn import DiffGATConv

    # as in the full suite's process: PyG then writes a generated propagate() into the class,
    # which the reference must leave out
    DiffGATConv(4, 4)

    out = tmp_path_factory.mktemp("site")
    # -W: a warning fails the build; -n: nitpicky cross-references; -q: warnings only
    with warnings.catch_warnings():  # Sphinx 11's deprecations inside napoleon and MyST, not ours
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        status = build_main(["-W", "-n", "--keep-going", "-q", "-b", "html",
                             str(ROOT / "docs"), str(out)])
    assert status == 0, "the site does not build with -W -n (warnings above)"
    return out


def read_inventory(path: Path) -> dict[str, str]:
    """objects.inv: four header lines, then zlib-compressed lines
    ``name domain:role priority uri dispname``; returns name -> domain:role."""
    raw = path.read_bytes()
    header, _, body = raw.partition(b"\n")
    assert header.startswith(b"# Sphinx inventory version 2")
    for _ in range(3):
        line, _, body = body.partition(b"\n")
        assert line.startswith(b"#")
    objects = {}
    for line in zlib.decompress(body).decode().splitlines():
        name, role = line.split(" ", 2)[:2]
        objects[name] = role
    return objects


def public_modules():
    """The packages (magicgnn.integrations has no ``__all__``: its modules are imported on
    first use) and their submodules that declare ``__all__`` (private ones left out)."""
    with warnings.catch_warnings():
        # importing a submodule must not touch magicgnn.rl's deprecated aliases; should one be
        # a deprecated alias module itself (magicgnn.rl.presets, ...), it is skipped below
        warnings.filterwarnings("error", message=".*is deprecated and goes in the next release",
                                category=DeprecationWarning)
        for name in PACKAGES:
            package = importlib.import_module(name)
            yield package
            for info in pkgutil.iter_modules(package.__path__, prefix=name + "."):
                if info.name.rpartition(".")[2].startswith("_"):
                    continue
                try:
                    module = importlib.import_module(info.name)
                except DeprecationWarning:  # a deprecated alias module: not API
                    continue
                except ImportError:  # an optional library missing (gfootball): not built either
                    continue
                if hasattr(module, "__all__"):
                    yield module


def documented_as(module, name: str, objects: dict[str, str]) -> str | None:
    """Where the reference documents ``module.name``: under that path, or under a package
    above it that exports the same object (``magicgnn.nn.SparseScheduler`` for
    ``magicgnn.nn.sparse_scheduler.SparseScheduler``)."""
    obj = getattr(module, name)
    parts = module.__name__.split(".")
    for end in range(len(parts), 1, -1):
        path = ".".join(parts[:end])
        if f"{path}.{name}" in objects and getattr(importlib.import_module(path), name, None) is obj:
            return f"{path}.{name}"
    return None


def test_reference_covers_every_public_name(built):
    objects = read_inventory(built / "objects.inv")
    modules = list(public_modules())
    assert {m.__name__ for m in modules} >= set(PACKAGES)
    missing = [f"{m.__name__}.{name}" for m in modules for name in getattr(m, "__all__", ())
               if documented_as(m, name, objects) is None]
    assert not missing, f"public names not in the API reference: {missing}"
    for package in PACKAGES:
        assert objects.get(package) == "py:module", package


def test_deprecated_aliases_are_not_documented(built):
    objects = read_inventory(built / "objects.inv")
    from magicgnn.rl import __all__ as rl_all

    aliases = ("RunSpec", "train_run", "PRESETS", "Preset", "from_preset", "train_and_compare")
    assert not [f"magicgnn.rl.{a}" for a in aliases if f"magicgnn.rl.{a}" in objects]
    assert not set(aliases) & set(rl_all)


def test_site_works_offline(built):
    """Equations are typeset by a local MathJax; no page loads a script from the network."""
    assert (built / "_static" / "tex-svg-full.js").is_file()
    page = (built / "reference" / "nn.html").read_text()
    assert 'src="../_static/tex-svg-full.js' in page
    assert "\\mathrm{LeakyReLU}" in page  # DiffGATConv's formula, left for MathJax
    for html in built.rglob("*.html"):
        text = html.read_text()
        assert '<script src="http' not in text and "cdn.jsdelivr" not in text, html
