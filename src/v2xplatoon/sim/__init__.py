"""The simulator core: parameters, batched dynamics, leader models, SSDPs, roll-outs, tasks and
evaluation (pure numpy functions of arrays and frozen parameters)."""
