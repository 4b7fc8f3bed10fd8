"""Open-loop input signals: true-Hz convention, envelopes, validation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sim.signals import SignalError, custom_from_csv, decaying_sine, sine, step, time_axis


def test_sine_uses_true_hz_and_starts_at_minimum() -> None:
    t = np.array([0.0, 3.75, 7.5, 11.25, 15.0])
    u = sine(1 / 15, t)
    np.testing.assert_allclose(u, [0.0, 3.0, 6.0, 3.0, 0.0], atol=1e-12)


def test_decaying_sine_envelope() -> None:
    t = np.arange(0, 300, 0.01)
    u = decaying_sine(1 / 15, t, decay_s=60.0)
    assert u[0] == pytest.approx(0.0)
    assert u.max() <= 6.0 + 1e-12 and u.min() >= -1e-12
    late = u[t > 240]
    assert np.ptp(late) < 6.0 * math.exp(-240 / 60) * 1.01
    np.testing.assert_allclose(u[t > 280].mean(), 3.0, atol=0.2)


def test_step() -> None:
    t = time_axis(3.0, 0.5)
    np.testing.assert_array_equal(step(t, at_s=1.0, to_v=7.0), [0, 0, 7, 7, 7, 7])


@pytest.mark.parametrize(
    ("call", "needle"),
    [
        (lambda: sine(-0.1, np.zeros(3)), "> 0"),
        (lambda: sine(0.0, np.zeros(3)), "> 0"),
        (lambda: sine(math.nan, np.zeros(3)), "finite"),
        (lambda: sine(0.1, np.zeros(3), amplitude_v=3.0, offset_v=4.5), "exceeds"),
        (lambda: sine(0.1, np.zeros(3), amplitude_v=3.0, offset_v=2.0), "below 0"),
        (lambda: decaying_sine(0.1, np.zeros(3), decay_s=-1.0), "decay_s"),
        (lambda: step(np.zeros(3), to_v=7.5), "outside"),
        (lambda: time_axis(-1.0, 0.01), "duration"),
    ],
)
def test_validation(call, needle: str) -> None:
    with pytest.raises(SignalError, match=needle):
        call()


def test_custom_csv(tmp_path: Path) -> None:
    f = tmp_path / "u.csv"
    f.write_text("t_s,voltage_v\n0.0,1.0\n0.05,2.0\n0.1,3.0\n")
    t, u = custom_from_csv(f, 0.025)
    np.testing.assert_allclose(t, [0, 0.025, 0.05, 0.075, 0.1], atol=1e-12)
    np.testing.assert_array_equal(u, [1, 1, 2, 2, 3])


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("time,volts\n0,1\n", "header"),
        ("t_s,voltage_v\n0,abc\n", "not a number"),
        ("t_s,voltage_v\n0,8\n", "outside"),
        ("t_s,voltage_v\n0,1\n0,2\n", "increase"),
        ("t_s,voltage_v\n", "no samples"),
    ],
)
def test_custom_csv_errors(tmp_path: Path, text: str, needle: str) -> None:
    f = tmp_path / "u.csv"
    f.write_text(text)
    with pytest.raises(SignalError, match=needle):
        custom_from_csv(f, 0.01)
