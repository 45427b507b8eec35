"""v2xplatoon: deep-reinforcement-learning platoon control with V2X information.

Reproduces and extends Lei, Liu, Zheng, Hanzo, "Deep Reinforcement Learning
Aided Platoon Control Relying on V2X Information", IEEE TVT 2022.
Importing the package registers the Gymnasium ids ``v2xplatoon/TwoVehicle-v0``
and ``v2xplatoon/Platoon-v0``.
"""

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
    "SSDP",
    "SSDP_REGISTRY",
    "StartBox",
    "Trajectory",
    "VehicleTask",
    "get_ssdp",
    "lqr_controller",
    "paper_platoon",
    "register_ssdp",
    "two_vehicle",
]
