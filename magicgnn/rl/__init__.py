"""Training: batched rollouts, the paper's policy gradient (and A2C / PPO / MAPPO), checkpoints,
logs, data-parallel scale-out and evaluation. See docs/training.md.

The trainer depends on the env contract (``magicgnn.envs.base``) and the policy interface
(``magicgnn.policies.base``) only. Runs (run specs and folders, presets, launching, loading,
plots) are :mod:`magicgnn.runs`, one layer up.
"""
from .config import ALGORITHMS, TrainConfig
from .trainer import Trainer
from .rollout import Collector, Batch, EnvLoop
from .evaluate import evaluate, communication_efficiency
from ._aliases import deprecated_getattr, same_names

__all__ = ["TrainConfig", "ALGORITHMS", "Trainer", "Collector", "Batch", "evaluate",
           "communication_efficiency", "EnvLoop"]

# moved to magicgnn.runs (deprecated here, for one release)
__getattr__ = deprecated_getattr(__name__, {
    **same_names("magicgnn.runs", ("RunSpec", "train_run", "from_preset", "train_and_compare",
                                   "PresetRun", "Comparison", "comparison_line")),
    "PRESETS": "magicgnn.runs:RUN_PRESETS", "Preset": "magicgnn.runs:RunPreset",
    "example_parser": "magicgnn.runs._examples:example_parser",
})
