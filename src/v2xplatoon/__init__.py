"""v2xplatoon: deep-reinforcement-learning platoon control with V2X information.

Reproduces and extends Lei, Liu, Zheng, Hanzo, "Deep Reinforcement Learning
Aided Platoon Control Relying on V2X Information", IEEE TVT 2022.
Importing the package registers the Gymnasium ids ``v2xplatoon/TwoVehicle-v0``
and ``v2xplatoon/Platoon-v0``. ``v2xplatoon.train``, ``load_run`` and ``Run`` are the
Python API of training runs (:mod:`v2xplatoon.api`, imported when first used).
"""

from typing import Any

from v2xplatoon.control.lqr import LinearController, lqr_controller
from v2xplatoon.envs import PlatoonEnv, PlatoonVectorEnv, register_envs
from v2xplatoon.sim.dynamics import PlatoonState
from v2xplatoon.sim.leader import GaussianLeader, ProfileLeader
from v2xplatoon.sim.params import PlatoonParams, paper_platoon, two_vehicle
from v2xplatoon.sim.rollout import Controller, Trajectory
from v2xplatoon.sim.ssdp import SSDP, SSDP_REGISTRY, Field, get_ssdp, register_ssdp
from v2xplatoon.sim.task import StartBox, VehicleTask

__version__ = "0.1.0"

register_envs()

_API = ("Run", "load_run", "train")


def __getattr__(name: str) -> Any:
    """The names of :mod:`v2xplatoon.api`, imported on first use (the training stack is
    not needed to build an env)."""
    if name in _API:
        from v2xplatoon import api

        return getattr(api, name)
    raise AttributeError(f"module 'v2xplatoon' has no attribute {name!r}")


__all__ = [
    "Controller",
    "Field",
    "GaussianLeader",
    "LinearController",
    "PlatoonEnv",
    "PlatoonParams",
    "PlatoonState",
    "PlatoonVectorEnv",
    "ProfileLeader",
    "Run",
    "SSDP",
    "SSDP_REGISTRY",
    "StartBox",
    "Trajectory",
    "VehicleTask",
    "get_ssdp",
    "load_run",
    "lqr_controller",
    "paper_platoon",
    "register_ssdp",
    "train",
    "two_vehicle",
]
