"""tools/same_flight.py: the bit-for-bit check the closing notes quote."""

import numpy as np
import same_flight


def test_identical_flights_and_each_kind_of_difference(tmp_path):
    a = {"t_s": np.arange(3.0), "lam_hat": np.array([[1.0, np.nan]]), "controller_step_us": [1.0]}
    np.savez(tmp_path / "a.npz", **a)
    np.savez(tmp_path / "b.npz", **{**a, "controller_step_us": [9.0]})  # timing: not the flight
    assert same_flight.main([str(tmp_path / "a.npz"), str(tmp_path / "b.npz")]) == 0
    b = {**a, "lam_hat": np.array([[1.0, 0.5]]), "extra": np.zeros(1)}
    d = same_flight.differences(a, b)
    assert d == ["extra: only in second", "lam_hat: 1 of 2 values differ"]  # NaN vs a number
    b = {**a, "t_s": np.arange(3.0) + np.array([0, 0, 1e-12])}
    assert same_flight.differences(a, b) == ["t_s: 1 of 3 values differ"]
    assert same_flight.main([str(tmp_path / "a.npz"), str(tmp_path / "missing.npz")]) == 2
