"""Training CFP-Net: YAML config, weighted data mix, resumable DDP-aware loop, logs.

``python -m cfpnet.train CONFIG.yaml`` or ``stereopipe train CONFIG.yaml``; under ``torchrun`` the
same command trains with DistributedDataParallel. See :mod:`cfpnet.train.loop`.
"""

from cfpnet.train.config import TrainConfig, TrainConfigError, config_from_dict, load_config
from cfpnet.train.loop import Trainer, TrainResult, Validator, run_training

__all__ = [
    "TrainConfig",
    "TrainConfigError",
    "TrainResult",
    "Trainer",
    "Validator",
    "config_from_dict",
    "load_config",
    "run_training",
]
