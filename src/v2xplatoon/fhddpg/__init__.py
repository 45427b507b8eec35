"""FH-DDPG (finite-horizon DDPG, docs/fhddpg.md) with batched ensembles, and a DDPG baseline.

* :class:`FHDDPGConfig` - validated hyper-parameters (paper Table 2 defaults);
* :class:`FHDDPGTrainer` - backward-induction training of an ensemble of
  ``(VehicleTask, seed)`` members with checkpointable steps;
* :class:`FHDDPGPolicy` - the trained time-indexed actors (a Controller);
* :func:`train_ddpg` - standard DDPG with a stationary actor (baseline).
"""

from v2xplatoon.fhddpg.config import CONFIG_PRESETS, FHDDPGConfig, preset
from v2xplatoon.fhddpg.ddpg import DDPGConfig, DDPGPolicy, train_ddpg
from v2xplatoon.fhddpg.members import Member
from v2xplatoon.fhddpg.policy import FHDDPGPolicy
from v2xplatoon.fhddpg.trainer import EvalHook, FHDDPGTrainer, ProgressFn, StepMetrics

__all__ = [
    "CONFIG_PRESETS",
    "DDPGConfig",
    "DDPGPolicy",
    "EvalHook",
    "FHDDPGConfig",
    "FHDDPGPolicy",
    "FHDDPGTrainer",
    "Member",
    "ProgressFn",
    "StepMetrics",
    "preset",
    "train_ddpg",
]
