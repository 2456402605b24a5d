"""Deprecated alias of :mod:`magicgnn.runs.model_folder` (model folders); goes in the next release."""
from ._aliases import deprecated_getattr, same_names

__getattr__ = deprecated_getattr(__name__, {**same_names('magicgnn.runs.model_folder', (
    'WEIGHTS', 'FORMAT', 'weights_path', 'portable_paths', 'export_model',
    'load_model_payload', 'state_dict_bytes',
))})
