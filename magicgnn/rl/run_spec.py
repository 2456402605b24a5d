"""Deprecated alias of :mod:`magicgnn.runs.run_spec` (run specs); goes in the next release."""
from ._aliases import deprecated_getattr, same_names

__getattr__ = deprecated_getattr(__name__, {**same_names('magicgnn.runs.run_spec', (
    'RunSpec',
))})
