"""Deprecated alias of :mod:`magicgnn.runs.quickstart` (the quick-start helpers; the examples' parser is private now); goes in the next release."""
from ._aliases import deprecated_getattr, same_names

__getattr__ = deprecated_getattr(__name__, {**same_names('magicgnn.runs.quickstart', (
    'PresetRun', 'from_preset', 'Comparison', 'train_and_compare', 'comparison_line',
)),
    'example_parser': 'magicgnn.runs._examples:example_parser',
})
