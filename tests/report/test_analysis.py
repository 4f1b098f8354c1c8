"""The report's measures on inputs whose answer is known."""

import numpy as np
import pytest

from report import analysis
from report.context import FAILS, HOLDS, OPEN, seed_comparison


def test_relative_change_is_zero_for_a_constant_state_and_scales_with_the_step():
    constant = np.ones((10, 4, 2, 3))
    assert analysis.relative_change(constant) == 0.0
    ramp = np.linspace(1.0, 2.0, 11)[:, None] * np.ones((11, 6))  # each step adds 0.1 to every entry
    expected = 0.1 / 1.5  # mean |step| over mean size
    assert analysis.relative_change(ramp) == pytest.approx(expected)
    assert analysis.relative_change(ramp) < analysis.relative_change(ramp[::2])  # bigger steps, more change


def test_turn_classes_from_the_wheel_commands():
    actions = np.array([[10.0, 10.0], [8.0, 12.0], [12.0, 8.0], [10.0, 10.5], [0.0, 0.0]])
    assert analysis.turn_classes(actions).tolist() == [1, 0, 2, 1, 1]  # left: the right wheel faster


def test_specialisation_sees_a_unit_switch():
    attention = np.zeros((4, 1, 2))
    attention[:2, 0] = [0.8, 0.2]  # left turns: unit 1
    attention[2:, 0] = [0.3, 0.7]  # right turns: unit 2
    by_class = analysis.attention_by_class(attention, np.array([0, 0, 2, 2]), analysis.TURN_CLASSES)
    (layer,) = analysis.specialisation(by_class)
    assert layer["switches"] and layer["dominant"] == [1, 2] and layer["max_gap"] == pytest.approx(0.5)


def test_linear_probe_separates_separable_classes_and_not_noise():
    rng = np.random.default_rng(1)
    y = rng.integers(0, 3, 600)
    x = rng.normal(size=(600, 8))
    x[:, 0] += 4 * y  # class in one feature
    assert analysis.linear_probe(x[:400], y[:400], x[400:], y[400:], 3) > 0.95
    noise = rng.normal(size=(600, 8))
    assert analysis.linear_probe(noise[:400], y[:400], noise[400:], y[400:], 3) < 0.5


def test_seed_comparison_rules():
    assert seed_comparison([0.5, 0.8, 0.98]) == HOLDS
    assert seed_comparison([0.5, 0.995]) == OPEN  # a seed inside the 1% margin
    assert seed_comparison([0.7, 1.2]) == OPEN
    assert seed_comparison([1.0, 1.3, 0.8]) == FAILS
