"""Deprecated alias of :mod:`magicgnn.runs.run_dir` (the run folder); goes in the next release."""
from ._aliases import deprecated_getattr, same_names

__getattr__ = deprecated_getattr(__name__, {**same_names('magicgnn.runs.run_dir', (
    'CHECKPOINT', 'RUN_SPEC', 'RUN_FILES', 'RUN_FOLDERS', 'LOCK_FILE', 'RunExistsError',
    'RunBusyError', 'remove_if_unused', 'training_lock', 'check_folder',
    'check_writable', 'prepare_train', 'load_run_spec',
))})
