"""Deprecated alias of :mod:`magicgnn.runs.presets` (run presets, renamed RunPreset / RUN_PRESETS); goes in the next release."""
from ._aliases import deprecated_getattr, same_names

__getattr__ = deprecated_getattr(__name__, {**same_names('magicgnn.runs.presets', (
    'STEPS_PER_EPOCH', 'ALGORITHM_FIELDS', 'get', 'available',
)),
    'PRESETS': 'magicgnn.runs.presets:RUN_PRESETS',
    'Preset': 'magicgnn.runs.presets:RunPreset',
})
