"""Flow-matching action-chunk policies, trained as stacked ensembles, with teacher-forced
deviation scoring and a time-modulated LoRA residual stage. Takes tensors; imports no other
anchorsweep package than core (the CUDA graph helper the simulation's control step shares).

The names below load their module on first use (PEP 562), so `policies.config`, which holds the
recipe's defaults and imports no torch, can be read by the sweep driver without loading torch.
"""

from importlib import import_module

_HOME = {
    "load_checkpoint": "checkpoint",
    "save_checkpoint": "checkpoint",
    "RANGE_FLOOR": "config",
    "STAGE1": "config",
    "STAGE2": "config",
    "ActSpec": "config",
    "DiffusionSpec": "config",
    "FourierSpec": "config",
    "LoraSpec": "config",
    "MatmulPrecision": "config",
    "NetworkSpec": "config",
    "PolicyConfig": "config",
    "VisionSpec": "config",
    "TrainConfig": "config",
    "steps_for_epochs": "config",
    "ChunkDataset": "data",
    "matmul_precision": "model",
    "ModuleEnsemble": "stacked",
    "Ensemble": "policy",
    "FlowPolicy": "policy",
    "ensemble_class": "networks",
    "deviation": "scoring",
    "expansion_sampler": "scoring",
    "EnsembleTrainResult": "training",
    "TrainResult": "training",
    "ema_weight_at": "training",
    "lr_at": "training",
    "train": "training",
    "train_ensemble": "training",
}

__all__ = sorted(_HOME)


def __getattr__(name: str):
    if name not in _HOME:
        raise AttributeError(f"module 'policies' has no attribute {name!r}")
    return getattr(import_module(f"policies.{_HOME[name]}"), name)
