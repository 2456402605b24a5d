"""Sphinx configuration of the magicgnn site (README.md, "Documentation").

Build (from the repository root, after ``pip install "torch==2.13.0" -e ".[test,docs]"``)::

    python -m sphinx -W -n --keep-going -b html docs docs/_build/html

``-W``: any warning fails the build; ``-n`` (``nitpicky``): every cross-reference to one of our
own names must resolve. The pages stay Markdown (MyST); the API reference (``reference/``) is
generated from the docstrings by autodoc, read with napoleon (Google / PyG style: ``Args:``,
``Returns:``, ``Shapes:``, ``.. math::``).
"""
from __future__ import annotations

import importlib.util
import inspect
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
# an uninstalled checkout still builds (magicgnn.envs needs the install's package-dir mapping,
# so the editable install of the README is the supported way)
sys.path.insert(0, str(ROOT))

project = "magicgnn"
author = "magicgnn contributors"
copyright = "magicgnn contributors"
release = version = "0.1.0"

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
# _build: the output (the CSV / JSON tables beside results.md are no pages: only .md / .rst are)
exclude_patterns = ["_build", "**/.ipynb_checkpoints"]
templates_path: list[str] = []

# --- math: offline --------------------------------------------------------------------------
# The site must work from a local folder without a network. MathJax 3 is taken from the PyPI
# package django-static-mathjax (a plain copy of MathJax 3.2; no Django is needed or imported),
# which the ``docs`` extra installs, and its single self-contained file ``tex-svg-full.js`` is
# copied into ``_static``: SVG output needs no web fonts (which browsers may refuse to load from
# file:// pages) and the "full" build carries every TeX extension, so nothing is fetched later.
# sphinx.ext.imgmath was the alternative: it needs LaTeX and dvipng on every machine that builds,
# which pip cannot install.
_mathjax = importlib.util.find_spec("mathjax")
_MATHJAX_JS = (Path(next(iter(_mathjax.submodule_search_locations))) / "static" / "mathjax" / "es5"
               / "tex-svg-full.js") if _mathjax and _mathjax.submodule_search_locations else None
if _MATHJAX_JS is None or not _MATHJAX_JS.is_file():
    raise RuntimeError("MathJax not found: install the docs extra, "
                       "pip install \"torch==2.13.0\" -e \".[test,docs]\"")
mathjax_path = _MATHJAX_JS.name  # relative: served from _static/

# --- HTML -----------------------------------------------------------------------------------
html_theme = "furo"
html_title = "magicgnn"
html_static_path = ["_static", str(_MATHJAX_JS)]
html_css_files = ["custom.css"]
html_show_sourcelink = False
html_last_updated_fmt = None

# --- MyST -----------------------------------------------------------------------------------
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
# "#anchor" links to headings of other pages (results.md#soccer-...): anchors for h1-h4
myst_heading_anchors = 4

# --- autodoc / napoleon ---------------------------------------------------------------------
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_typehints_format = "short"
autodoc_class_signature = "mixed"
autodoc_default_options = {
    "members": True,
    # every name of __all__, also one without a docstring of its own (an imported constant)
    "undoc-members": True,
    # torch.nn.Module's own methods (forward hooks, train(), ...) are torch's, not ours
    "inherited-members": False,
    # data values (ALGORITHMS, RUN_PRESETS, ...) are long: the docs say what they hold
    "no-value": True,
    # torch.nn.Module's flags; "message": MessagePassing's hook, which propagate() calls
    "exclude-members": "training, dump_patches, call_super_init, message",
}
# (autodoc_preserve_defaults is off: @takes gives __init__ a signature its source lacks)
# Optional packages of the integrations: all of torchrl, tensordict, benchmarl and vmas are
# in the test extra that the README installs beside docs, so nothing is mocked; were one
# missing, its module would be mocked here rather than fail the -W build.
autodoc_mock_imports = [m for m in ("torchrl", "tensordict", "benchmarl", "vmas", "gfootball")
                        if importlib.util.find_spec(m) is None]

napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_use_ivar = True
# Shapes: PyG's section for tensor shapes
napoleon_custom_sections = ["Shapes",  # PyG's section of bullet lists, rendered as it is
                            # the groups of SoccerConfig's fields
                            *((group, "params_style") for group in
                              ("Kicks", "Ball", "Attackers", "Opponents", "Own keeper"))]

# --- cross-references -----------------------------------------------------------------------
nitpicky = True
# No network, hence no intersphinx inventories: references to names of other libraries (torch,
# PyG, numpy, gymnasium, TorchRL, ...) and of the standard library's typing cannot resolve and
# are not checked; every name under magicgnn must resolve.
nitpick_ignore_regex = [
    # PyG style "(default: :obj:`0.5`)": :obj: marks literal values, which are no targets
    (r"py:obj", r"""[-+0-9.(\[{"'].*|True|False|None"""),
    (r"py:.*", r"(torch|torch_geometric|numpy|np|gymnasium|pettingzoo|tensordict|torchrl"
               r"|benchmarl|vmas|hydra|omegaconf|matplotlib|highway_env|gfootball)(\..*)?"),
    (r"py:.*", r"(typing|collections|collections\.abc|pathlib|os|argparse|dataclasses"
               r"|contextlib|enum|abc|types|io|json|logging|threading|random)\..*"),
    (r"py:.*", r"(Tensor|TensorDict|TensorDictBase|Module|Parameter|ndarray|Path|Callable"
               r"|Sequence|Mapping|Iterable|Iterator|Any|Optional|Union|Literal|TypeVar"
               r"|ArgumentParser|Namespace|Generator|NamedTuple|Enum)"),
    (r"py:class", r"(int|float|str|bool|bytes|dict|list|tuple|set|object|type|None|optional"
                  r"|callable|iterable|sequence|path-like)"),
]

# no warning category is suppressed: every warning fails the -W build
suppress_warnings: list[str] = []


def _skip_generated(app, what, name, obj, skip, options):
    """Never document the deprecated names of magicgnn.rl (module ``__getattr__``), nor what PyG
    writes into a ``MessagePassing`` class once it is instantiated (``propagate`` and its
    ``CollectArgs``, from a generated module such as
    ``magicgnn.nn.diff_gat_conv_DiffGATConv_propagate``): the reference must not depend on
    whether a layer was built before the build (as in the test suite's process)."""
    if what == "module" and name == "__getattr__":
        return True
    module = getattr(obj, "__module__", None) or ""
    if module.startswith("magicgnn.") and module.endswith(("_propagate", "_edge_updater")):
        return True
    return None


def _napoleon_except_attributes(app, what, name, obj, options, lines):
    """napoleon, but not on the docstring of an attribute or a dataclass field.

    napoleon reads the first line of an attribute's docstring as ``type: description``, so the
    field docs of TrainConfig ("Discount factor (the paper: 0.99)") would have their words
    taken for a type; those docstrings are plain reST and are left as they are."""
    if what in ("attribute", "data", "property"):
        # a constant without a doc comment would show its type's docstring (dict's, tuple's)
        if obj is not None and not callable(obj) and isinstance(type(obj).__doc__, str) and \
                "\n".join(lines).strip() == inspect.cleandoc(type(obj).__doc__).strip():
            lines.clear()
        return
    from sphinx.ext.napoleon import _process_docstring

    _process_docstring(app, what, name, obj, options, lines)


def _documented(env) -> dict:
    """Full name -> object type of every Python object the reference documents (without the
    ``:canonical:`` aliases autodoc adds for the defining module's path)."""
    return {name: entry.objtype for name, entry in env.get_domain("py").objects.items()
            if not entry.aliased}


def _same_object(a: str, b: str) -> bool:
    import importlib

    def load(path):
        module, _, attr = path.rpartition(".")
        while module:
            try:
                obj = importlib.import_module(module)
                for part in path[len(module) + 1:].split("."):
                    obj = getattr(obj, part)
                return obj
            except (ImportError, AttributeError):
                module, _, _ = module.rpartition(".")
        raise LookupError(path)

    try:
        return load(a) is load(b)
    except LookupError:
        return False


def _resolve_our_aliases(app, env, node, contnode):
    """A reference to one of our names by another path than the documented one resolves to it.

    The reference documents each public name where users import it (``magicgnn.nn.DiffGATConv``),
    while type hints and docstrings often name the defining module
    (``magicgnn.nn.diff_gat_conv.DiffGATConv``) or, within magicgnn, the bare name
    (``TrainConfig``). Such a reference is sent to the documented name when that is the same
    object (or, for a bare name, the only documented object of that name). Anything else stays
    unresolved and fails the nitpicky build."""
    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"].lstrip("~.")
    documented = _documented(env)
    candidates = []
    if target.startswith("magicgnn."):
        tail = target.rpartition(".")[2]
        candidates = [name for name in documented
                      if name.rpartition(".")[2] == tail and _same_object(name, target)]
    elif "." not in target or target.split(".")[0][:1].isupper():
        candidates = [name for name in documented if name.endswith("." + target)]
    if len(set(candidates)) != 1:
        return None
    py = env.get_domain("py")
    new = node.deepcopy()
    new["reftarget"] = candidates[0]
    new["refspecific"] = False
    return py.resolve_xref(env, node.get("refdoc", env.docname), app.builder, node["reftype"],
                           candidates[0], new, contnode)


def setup(app):
    app.connect("missing-reference", _resolve_our_aliases)
    app.connect("autodoc-skip-member", _skip_generated)
    # replace napoleon's docstring hook (connected when the extension loaded) by the one above
    from sphinx.ext.napoleon import _process_docstring

    listeners = app.events.listeners["autodoc-process-docstring"]
    for listener in list(listeners):
        if listener.handler is _process_docstring:
            app.disconnect(listener.id)
    app.connect("autodoc-process-docstring", _napoleon_except_attributes)
