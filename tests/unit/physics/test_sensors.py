"""The sensor chain (vbi_bayes.sensors): the keys and their errors, the white noise's density
convention against a periodogram, the drift's random walk, quantisation, the anti-aliasing
filter, and a decimated record through the dataset and the inverse map."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.signal

from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.sensors import (
    AA_FRACTION,
    SensorChain,
    add_drift,
    add_white,
    anti_alias,
    decimation_factor,
    density_to_sd,
    quantise,
    sd_to_density,
    sensor_chain,
)
from vbi_bayes.simulation import measurement_noise, simulate

CH = ("z_s1", "z_s2", "z_u1", "z_u2")


def chain(n_ch=1, factor=1, dt=1e-3, density=0.0, drift=0.0, lsb=0.0) -> SensorChain:
    return SensorChain(factor, dt, np.full(n_ch, density), np.zeros(n_ch), np.full(n_ch, drift),
                       lsb)  # fmt: skip


def test_keys_parse_round_trip_and_give_one_line_errors():
    keys = ["noise_percent=0", "noise_density=1e-5", "output_rate=500",
            "offset=[1e-3, 0, 0, 2e-3]", "drift=1e-5", "quantisation=4e-5"]  # fmt: skip
    m = load_model("paper2021", [f"measurement.{k}" for k in keys])
    s = m.measurement
    assert (s.noise_density, s.output_rate, s.offset, s.drift, s.quantisation) == (
        (1e-5,), 500.0, (1e-3, 0.0, 0.0, 2e-3), (1e-5,), 4e-5)  # fmt: skip
    c = sensor_chain(s, CH, 1e-3)
    assert (c.factor, c.dt) == (2, 2e-3)
    np.testing.assert_array_equal(c.density, [1e-5] * 4)
    bad = {
        "measurement.noise_percent=0.01 measurement.noise_density=1e-5": (
            r"\[measurement\] give either noise_percent \(0.01\) or noise_density"
        ),
        "measurement.noise_density=-1.0": r"noise_density: must be >= 0",
        "measurement.noise_density=[]": r"noise_density: must be a number or a non-empty",
        "measurement.drift=[1.0,'a']": r"drift\[1\]: must be a number",
    }
    for overrides, message in bad.items():
        with pytest.raises(ConfigError, match=message):
            load_model("paper2021", overrides.split())
    with pytest.raises(ConfigError, match=r"offset: 2 values; one, or one per channel \(4"):
        sensor_chain(dataclasses.replace(s, offset=(1.0, 2.0)), CH, 1e-3)
    with pytest.raises(ConfigError, match=r"output_rate: 300 Hz is not 1 / \(m dt\)"):
        decimation_factor(300.0, 1e-3)
    assert decimation_factor(0.0, 1e-3) == 1 and decimation_factor(1000.0, 1e-3) == 1
    assert decimation_factor(100.0, 5e-4) == 20


def test_white_noise_has_the_stated_density_on_a_periodogram():
    """sd = D sqrt(rate / 2); scipy's one-sided Welch PSD of the noise is D^2 (within 2 %)."""
    D, rate = 2.25e-4, 200.0  # an ADXL355's 22.9 ug/sqrt(Hz)
    c = chain(n_ch=8, dt=1 / rate, density=D)
    assert c.white_sd[0] == pytest.approx(D * 10.0, rel=1e-15)
    assert sd_to_density(density_to_sd(D, rate), rate) == pytest.approx(D, rel=1e-15)
    noise = add_white(np.zeros((200_000, 8)), c, np.random.default_rng(1))
    f, psd = scipy.signal.welch(noise, fs=rate, nperseg=1024, axis=0)
    inner = (f > 5) & (f < 95)
    assert np.mean(psd[inner]) == pytest.approx(D * D, rel=0.02)
    assert np.std(noise) == pytest.approx(D * 10.0, rel=0.01)


def test_drift_is_a_random_walk_from_zero_and_quantisation_rounds():
    D, dt = 1e-3, 0.01
    walk = add_drift(np.zeros((101, 20_000)), chain(20_000, dt=dt, drift=D),
                     np.random.default_rng(2))  # fmt: skip
    np.testing.assert_array_equal(walk[0], 0.0)
    # Var d_k = D^2 dt k, increments independent
    assert np.var(walk[-1]) == pytest.approx(D * D * dt * 100, rel=0.03)
    steps = np.diff(walk, axis=0)
    assert abs(np.corrcoef(steps[1:].ravel(), steps[:-1].ravel())[0, 1]) < 0.01
    lsb = 3.9e-5
    x = np.random.default_rng(3).uniform(-1e-2, 1e-2, (100_000, 1))
    q = quantise(x, chain(lsb=lsb), None)
    np.testing.assert_allclose(q / lsb, np.round(q / lsb), atol=1e-9)
    assert np.var(q - x) == pytest.approx(lsb * lsb / 12, rel=0.02)


def test_anti_aliasing_filter_keeps_the_band_and_removes_what_would_alias():
    dt, factor = 1e-3, 5  # 1 kHz simulation, 200 Hz record, -3 dB at 80 Hz (per pass)
    c = chain(factor=factor, dt=factor * dt)
    t = np.arange(20_000) * dt
    mid = slice(2000, -2000)  # away from the ends (a zero-phase filter runs both ways)
    for f, gain in ((10.0, 1.0), (30.0, 1.0), (AA_FRACTION * 200, 0.5)):
        y = anti_alias(np.sin(2 * np.pi * f * t)[:, None], c, None)[mid, 0]
        assert np.max(np.abs(y)) == pytest.approx(gain, abs=2e-3)
    y = anti_alias(np.sin(2 * np.pi * 180.0 * t)[:, None], c, None)  # aliases to 20 Hz
    assert np.max(np.abs(y[mid])) < 1e-3
    x = np.ones((100, 1))
    assert anti_alias(x, chain(), None) is x  # no decimation: no filter


@pytest.fixture(scope="module")
def decimated():
    model = load_model("paper2021", [
        "scenario.duration=5.0", "measurement.noise_percent=0", "measurement.output_rate=500",
        "measurement.noise_density=1e-5", "measurement.offset=[1e-3, 0.0, -2e-3, 0.0]",
        "measurement.drift=2e-5", "measurement.quantisation=3.9e-5",
    ])  # fmt: skip
    sim = simulate(model, warn=False)
    return model, sim, sim.to_dataset()


def test_a_decimated_record_reaches_the_dataset_and_the_inverse_map(decimated):
    model, sim, ds = decimated
    assert ds.sizes["time"] == 2500 and ds.attrs["dt"] == 2e-3 and ds.attrs["simulation_dt"] == 1e-3
    np.testing.assert_allclose(np.diff(ds["time"].values), 2e-3, rtol=1e-9)
    sos = scipy.signal.butter(4, 200.0, fs=1000.0, output="sos")  # the chain's, written out
    clean = scipy.signal.sosfiltfilt(sos, sim.acceleration_clean, axis=0)[::2]
    np.testing.assert_allclose(ds["acceleration_clean"].values, clean, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(ds["road_profile"].values, sim.road_profile[::2])
    noise = ds["acceleration"].values - clean
    assert np.mean(noise[:, 0]) == pytest.approx(1e-3, abs=5e-5)  # the offset
    assert np.mean(noise[:, 2]) == pytest.approx(-2e-3, abs=5e-5)
    lsb = 3.9e-5
    np.testing.assert_allclose(ds["acceleration"].values / lsb,
                               np.round(ds["acceleration"].values / lsb), atol=1e-6)  # fmt: skip
    meas = Measurement.from_dataset(ds, list(ds["channel"].values))
    assert meas.dt == pytest.approx(2e-3, rel=1e-12)
    p = InverseProblem(meas, model, ["EI", "rhoA"])
    assert p.residual(np.array([[1.0, 1.0]])).shape == (1, p.x.size)


def test_without_sensor_keys_the_record_is_what_it_was(decimated):
    """No sensor key: the noise is the paper's alone, bit for bit, on the simulation's grid."""
    model, sim, _ = decimated
    m = dataclasses.replace(model.measurement, noise_percent=0.01, noise_density=(),
                            output_rate=0.0, offset=(), drift=(), quantisation=0.0)  # fmt: skip
    ds = sim.to_dataset(m)
    expected = sim.acceleration_clean + measurement_noise(sim.acceleration_clean, sim.vehicle,
                                                          0.01, m.noise_kind, m.seed)  # fmt: skip
    np.testing.assert_array_equal(ds["acceleration"].values, expected)
    assert "noise_density" not in ds.attrs and ds.sizes["time"] == sim.time.size


@pytest.mark.slow
def test_a_decimated_record_survives_its_file_and_a_csv_import(decimated, tmp_path):
    import json

    from vbi_bayes.io import read_csv_measurement, read_dataset, write_dataset

    _, _, ds = decimated
    back = read_dataset(write_dataset(ds, tmp_path / "rec.nc"))
    assert json.loads(back.attrs["offset"]) == [1e-3, 0.0, -2e-3, 0.0]
    assert json.loads(back.attrs["noise_white_sd"])[0] == pytest.approx(
        np.hypot(1e-5 * np.sqrt(250.0), 3.9e-5 / np.sqrt(12.0)), rel=1e-12
    )
    t, a = ds["time"].values, ds["acceleration"].values
    rows = ["time,z_s1,z_s2,z_u1,z_u2,speed,x0"]
    rows += [",".join(repr(float(v)) for v in [t[k], *a[k], 10.0, -20.0]) for k in range(t.size)]
    (tmp_path / "rec.csv").write_text("\n".join(rows) + "\n")
    imported = read_csv_measurement(tmp_path / "rec.csv", list(CH))
    assert imported.attrs["dt"] == pytest.approx(2e-3, rel=1e-12)
    np.testing.assert_array_equal(imported["acceleration"].values, a)
