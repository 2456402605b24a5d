"""Deprecated alias of :mod:`magicgnn.runs.plotting` (plots); goes in the next release."""
from ._aliases import deprecated_getattr, same_names

__getattr__ = deprecated_getattr(__name__, {**same_names('magicgnn.runs.plotting', (
    'METRIC_LABELS', 'X_LABELS', 'save_figure', 'metric_label', 'group_label', 'curves',
    'plot_learning_curves',
))})
