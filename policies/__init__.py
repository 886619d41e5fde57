"""Flow-matching action-chunk policies, trained as stacked ensembles, with teacher-forced
deviation scoring and a time-modulated LoRA residual stage. Takes tensors; imports no other
anchorsweep package than core (the CUDA graph helper the simulation's control step shares)."""

from policies.checkpoint import load_checkpoint, save_checkpoint
from policies.config import (
    RANGE_FLOOR,
    STAGE1,
    STAGE2,
    LoraSpec,
    PolicyConfig,
    TrainConfig,
    steps_for_epochs,
)
from policies.data import ChunkDataset
from policies.model import matmul_precision
from policies.policy import Ensemble, FlowPolicy
from policies.scoring import deviation, expansion_sampler, top_k
from policies.training import (
    EnsembleTrainResult,
    TrainResult,
    ema_weight_at,
    lr_at,
    train,
    train_ensemble,
)

__all__ = [
    "RANGE_FLOOR",
    "STAGE1",
    "STAGE2",
    "ChunkDataset",
    "Ensemble",
    "EnsembleTrainResult",
    "FlowPolicy",
    "LoraSpec",
    "PolicyConfig",
    "TrainConfig",
    "TrainResult",
    "deviation",
    "ema_weight_at",
    "expansion_sampler",
    "load_checkpoint",
    "lr_at",
    "matmul_precision",
    "save_checkpoint",
    "steps_for_epochs",
    "top_k",
    "train",
    "train_ensemble",
]
