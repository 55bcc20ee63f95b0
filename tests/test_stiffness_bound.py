"""The stiffness bound's pieces: the reducer's torque along a deflection history, and the fit
of that law, checked against a stepwise reference and a law with known parameters."""

from types import SimpleNamespace

import numpy as np
import pytest

from drake_jointest.experiments.stiffness_bound import fit_reducer, stiffness_bound
from drake_jointest.plant.errors import ReducerLaw
from drake_jointest.validation import ConfigError


def _law(K=2e5, r=0.35, dt=4e-4, b=5e-5, H=30.0):
    return ReducerLaw(stiffness=np.array([K]), backlash=np.array([b]),
                      soft_stiffness=np.array([r * K]), soft_deflection=np.array([dt]),
                      hysteresis_torque=np.array([H]), hysteresis_stiffness=np.array([0.5 * K]))


def _history(T=3000, seed=3):
    t = np.arange(T) * 1e-3
    rng = np.random.default_rng(seed)
    envelope = 0.6e-3 * (1.0 + np.sin(2 * np.pi * 0.4 * t))
    d = envelope * np.sin(2 * np.pi * 1.7 * t) + 2e-4 * np.sin(2 * np.pi * 5.3 * t + 1.0)
    d[1000:1300] = d[1000]   # a hold
    return t, d + 1e-6 * rng.standard_normal(T)


def test_torque_history_steps_the_dahl_element_like_hysteresis_step():
    law = ReducerLaw(stiffness=np.array([1e5, 2e5]), backlash=np.array([1e-5, 0.0]),
                     soft_stiffness=np.array([5e4, 2e5]), soft_deflection=np.array([2e-4, 0.0]),
                     hysteresis_torque=np.array([10.0, 0.0]),
                     hysteresis_stiffness=np.array([5e4, 1e5]))
    _, d = _history()
    delta = np.stack([d, -2.0 * d], axis=1)
    z, reference = np.zeros(2), []
    for k in range(delta.shape[0]):
        z = law.hysteresis_step(z, delta[k] - delta[max(k - 1, 0)])
        reference.append(law.spring_torque(delta[k]) + z)
    got = law.torque_history(delta)
    np.testing.assert_allclose(got, np.array(reference), rtol=0, atol=1e-9)
    # The friction saturates at ±H and the second joint, without hysteresis, is its spring.
    friction = got[:, 0] - law.spring_torque(delta)[:, 0]
    assert np.abs(friction).max() <= 10.0 + 1e-12 and np.abs(friction).max() > 9.0
    np.testing.assert_allclose(got[:, 1], 2e5 * delta[:, 1], rtol=1e-12)


def test_fit_reducer_recovers_the_stiff_rate_where_a_secant_does_not():
    t, d = _history()
    truth = _law()
    rng = np.random.default_rng(7)
    rate = np.gradient(d, 1e-3)
    v = np.gradient(d, 1e-3) * 10.0
    other = np.tanh(v / 0.05)   # a motor-side term the fit must profile out
    torque = (truth.torque_history(d[:, None])[:, 0] + 40.0 * rate + 15.0 * other
              + 2.0 * rng.standard_normal(d.size))
    law, rms = fit_reducer(deflection=d, torque=torque,
                           regressors=np.stack([rate, other], axis=1),
                           nominal_stiffness=1.5e5)
    assert law.stiffness[0] == pytest.approx(2e5, rel=0.03)
    assert rms == pytest.approx(2.0, rel=0.1)
    secant = (d @ torque) / (d @ d)
    assert abs(secant / 2e5 - 1.0) > 0.15


def test_stiffness_bound_refuses_a_log_without_ground_truth():
    with pytest.raises(ConfigError, match="ground truth"):
        stiffness_bound(SimpleNamespace(has_ground_truth=False, meta={}))


def test_summary_counts_the_robots_within_15_percent_and_the_table_shows_them():
    from drake_jointest.experiments.stiffness_bound import (
        FITS,
        stiffness_markdown,
        summarize,
    )

    rows = {0: {name: [1.0, 0.80, 1.20] for name in FITS},
            1: {name: [1.1, 0.86, 1.16] for name in FITS}}
    for row in rows.values():
        row["accelerometer_std"] = [0.1, 0.2, 0.3]
    s = summarize(rows)
    assert s["secant"]["within_15_percent"] == [2, 1, 0]
    assert s["secant"]["mean"] == pytest.approx([1.05, 0.83, 1.18])
    assert s["accelerometer"]["mean_std"] == pytest.approx([0.1, 0.2, 0.3])
    assert "mean_std" not in s["reducer"]
    table = stiffness_markdown({"robots": rows, "summary": s})
    assert "| true deflection, one K through the origin | 1.05 ± 0.05 [2/2] | 0.83 ± 0.03 [1/2]" \
        in table
    assert "0.83 ± 0.03 (0.20) [1/2]" in table


def test_on_the_twin_the_secant_is_the_nominal_stiffness(square_path_log):
    """The bound's plumbing on the estimator's twin (linear reducer, K_J = nominal): eq. (3)
    read backwards gives the torque, the true deflection its secant to 1 % on J1-J3
    (measured 0.998, 1.0004, 1.0004). The reducer law's own fit is not held to it: on this
    path its five parameters trade against the stiff rate even here (README: 0.90, 1.10,
    1.04)."""
    bound = stiffness_bound(square_path_log)
    np.testing.assert_allclose(bound["secant"], 1.0, atol=0.01)
    assert all(abs(k - 1.0) < 0.2 for k in bound["reducer"])
