"""Sensor model: quantisation, offsets, seeded noise, fault hooks."""

from __future__ import annotations

import numpy as np
import pytest

from plant_emulator import PlantState, SensorModel, SensorParams

STATE = PlantState(x1=0.0123456, x2=0.0, x3=4.5e5, x4=4.2e5)


def test_encoder_quantises_to_the_nearest_count_with_zero_offset():
    model = SensorModel(SensorParams(encoder_resolution_m=1e-5, encoder_zero_counts=1000))
    for x1 in np.linspace(-0.5, 0.5, 101) + 3.3e-6:
        counts = model.sample(PlantState(x1=float(x1), x2=0.0, x3=3e5, x4=3e5), 6e5).encoder_counts
        assert isinstance(counts, int)
        assert abs((counts - 1000) * 1e-5 - x1) <= 0.5e-5 + 1e-15


def test_pressure_offsets_and_noise_statistics():
    params = SensorParams(pressure_offset_a_pa=500.0, pressure_offset_b_pa=-300.0, pressure_offset_supply_pa=100.0,
                          pressure_noise_a_pa=200.0, pressure_noise_b_pa=50.0, pressure_noise_supply_pa=0.0, seed=3)
    model = SensorModel(params)
    samples = np.array([[r.pressure_a_pa, r.pressure_b_pa, r.pressure_supply_pa]
                        for r in (model.sample(STATE, 6e5) for _ in range(4000))])
    assert samples[:, 0].mean() == pytest.approx(4.5e5 + 500.0, abs=20.0)
    assert samples[:, 1].mean() == pytest.approx(4.2e5 - 300.0, abs=5.0)
    assert samples[:, 0].std() == pytest.approx(200.0, rel=0.1)
    assert samples[:, 1].std() == pytest.approx(50.0, rel=0.1)
    assert np.all(samples[:, 2] == 6e5 + 100.0)


def test_noise_is_reproducible_with_a_seed():
    def sequence(seed: int) -> list[float]:
        model = SensorModel(SensorParams(pressure_noise_a_pa=100.0, seed=seed))
        return [model.sample(STATE, 6e5).pressure_a_pa for _ in range(20)]

    assert sequence(7) == sequence(7)
    assert sequence(7) != sequence(8)


def test_freeze_encoder_pressures_and_noise_multiplier():
    model = SensorModel(SensorParams(encoder_resolution_m=1e-6, pressure_noise_a_pa=100.0))
    first = model.sample(STATE, 6e5)
    model.freeze_encoder()
    moved = PlantState(x1=0.2, x2=0.0, x3=3e5, x4=3e5)
    assert model.sample(moved, 6e5).encoder_counts == first.encoder_counts
    model.release_encoder()
    assert model.sample(moved, 6e5).encoder_counts == 200000
    frozen = model.sample(moved, 6e5)
    model.freeze_pressures()
    assert model.sample(STATE, 6e5).pressure_a_pa == frozen.pressure_a_pa
    model.release_pressures()
    model.set_noise_multiplier(0.0)
    assert model.sample(STATE, 6e5).pressure_a_pa == 4.5e5
    model.set_noise_multiplier(10.0)
    noisy = np.array([model.sample(STATE, 6e5).pressure_a_pa for _ in range(2000)])
    assert noisy.std() == pytest.approx(1000.0, rel=0.1)
    with pytest.raises(ValueError):
        model.set_noise_multiplier(-1.0)
