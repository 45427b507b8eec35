"""SSDP registry: dimensions (docs/ssdps.md §2), layout, user-defined topologies."""

import numpy as np
import pytest

from v2xplatoon.sim import dynamics, params
from v2xplatoon.sim.ssdp import SSDP, SSDP_REGISTRY, Field, get_ssdp, register_ssdp

TWO_VEHICLE_DIMS = {"P1": 3, "P2": 4, "P3": 5}
PLATOON_DIMS = {"P4": 5, "PF2": 7, "PLF": 7, "TPF": 9, "TPLF": 11, "P5": 17, "P6": 20}


@pytest.mark.parametrize("name,dim", TWO_VEHICLE_DIMS.items())
def test_two_vehicle_dims(name, dim):
    assert get_ssdp(name).dim(1, 2) == dim


@pytest.mark.parametrize("name,dim", PLATOON_DIMS.items())
def test_platoon_vehicle4_dims(name, dim):
    assert get_ssdp(name).dim(4, 6) == dim


def test_layout_order_follows_spec():
    assert get_ssdp("P3").columns(1, 2) == [
        (1, "e_p"),
        (1, "e_v"),
        (1, "acc"),
        (0, "acc"),
        (0, "u"),
    ]
    assert get_ssdp("TPLF").labels(4, 6)[5:] == [
        "e_p[2]",
        "e_v[2]",
        "acc[2]",
        "u[2]",
        "acc[0]",
        "u[0]",
    ]


def test_observe_gathers_the_right_values():
    p = params.paper_platoon()
    rng = np.random.default_rng(0)
    s = dynamics.state_from_errors(
        rng.normal(size=(3, 6)), rng.normal(size=(3, 6)), rng.normal(size=(3, 6)), p
    )
    u = rng.normal(size=(3, 6))
    obs = get_ssdp("PLF").observe(s, u, 4)
    np.testing.assert_array_equal(obs[:, 0], s.spacing_error[:, 4])
    np.testing.assert_array_equal(obs[:, 4], u[:, 3])
    np.testing.assert_array_equal(obs[:, 5], s.acc[:, 0])
    np.testing.assert_array_equal(obs[:, 6], u[:, 0])


def test_user_registered_topology():
    s = SSDP("TEST_PF3", "PF", (Field("pred", ("acc", "u", "e_p")),), "test")
    try:
        register_ssdp(s)
        assert get_ssdp("TEST_PF3").dim(3, 6) == 6
        with pytest.raises(ValueError, match="already registered"):
            register_ssdp(s)
    finally:
        SSDP_REGISTRY.pop("TEST_PF3", None)


def test_bad_ssdp_requests():
    with pytest.raises(ValueError, match="unknown SSDP 'P9'"):
        get_ssdp("P9")
    with pytest.raises(ValueError, match="vehicle >= 2"):
        get_ssdp("TPF").dim(1, 6)
    with pytest.raises(ValueError, match="vehicle: must be a follower index in 1..5"):
        get_ssdp("P4").dim(6, 6)
    with pytest.raises(ValueError, match="not known"):
        SSDP("BAD", "x", (Field("followers", ("u",)),)).dim(2, 6)
    with pytest.raises(ValueError, match="unknown selector"):
        Field("neighbours", ("acc",))
