"""The one vehicle model: B_nu_omega against the paper's matrix eqs. (5), (15)-(16), overrides."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexftc.model.vehicle import G_M_S2, Vehicle, VehicleError


def test_B_nu_omega_is_the_papers_matrix_5():
    v = Vehicle()
    kT, kM, l = v.k_T_N_s2, v.k_M_N_m_s2, v.arm_length_m
    s3 = math.sqrt(3.0) / 2.0
    paper = np.array(
        [
            [kT, kT, kT, kT, kT, kT],
            [-0.5 * l * kT, -l * kT, -0.5 * l * kT, 0.5 * l * kT, l * kT, 0.5 * l * kT],
            [s3 * l * kT, 0.0, -s3 * l * kT, -s3 * l * kT, 0.0, s3 * l * kT],
            [-kM, kM, -kM, kM, -kM, kM],
        ]
    )
    np.testing.assert_allclose(v.B_nu_omega, paper, rtol=1e-12, atol=1e-18)
    assert np.linalg.matrix_rank(v.B_nu_omega) == 4  # full row rank, as the paper states


def test_hover_and_normalisation_15_16():
    v = Vehicle()
    assert v.B_nu_omega[0] @ np.full(6, v.omega_hover_rad_s**2) == pytest.approx(v.mass_kg * G_M_S2)
    assert 535.0 < v.omega_hover_rad_s < 536.0  # ARCHITECTURE.md: ~536 rad/s
    u_bar = np.array([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
    u = v.u_bar_to_u(u_bar)
    np.testing.assert_allclose(v.u_to_u_bar(u), u_bar, atol=1e-15)
    lam = np.array([1.0, 1.0, 0.3, 1.0, 0.0, 1.0])
    # eq. (16): nu - nu_offset = B S Lambda u_bar
    np.testing.assert_allclose(
        v.B_nu_omega @ (lam * u) - v.nu_offset(lam), v.B_bar @ (lam * u_bar), rtol=1e-12
    )


def test_overrides_apply_and_bad_ones_name_the_field():
    v = Vehicle.from_overrides({"mass_kg": 2.0, "inertia_kg_m2": [0.04, 0.05, 0.1]})
    assert v.mass_kg == 2.0 and v.J[2, 2] == 0.1
    for bad, needle in [
        ({"mass": 2.0}, "vehicle.mass"),
        ({"mass_kg": -1.0}, "vehicle.mass_kg"),
        ({"mass_kg": True}, "vehicle.mass_kg"),
        ({"omega_min_rad_s": 900.0}, "vehicle.omega_min_rad_s"),
        ({"inertia_kg_m2": [1.0, 2.0]}, "vehicle.inertia_kg_m2"),
        ({"inertia_kg_m2": [[1, 0, 0], [0, -1, 0], [0, 0, 1]]}, "vehicle.inertia_kg_m2"),
        ({"k_T_N_s2": math.nan}, "vehicle.k_T_N_s2"),
    ]:
        with pytest.raises(VehicleError) as e:
            Vehicle.from_overrides(bad)
        assert needle in str(e.value)
