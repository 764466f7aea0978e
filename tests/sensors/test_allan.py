"""Allan deviation (allantools) of long static IMU records recovers the configured white noise (N),
bias instability (B) and random walk (K), each within 10 %, with the right slopes.

Method: overlapping Allan variance of each axis at log-spaced taus, averaged over the three axes, then a
least-squares fit (relative residuals, non-negative) of the sum of the three independent processes'
Allan variances (IEEE Std 952-1997 annex C; GM form from the first-order Markov process):
    AVAR(tau) = N^2 / tau + sigma_gm^2 h(tau / Tc) + K^2 tau / 3,
    h(x) = (2 / x) [1 - (3 - 4 e^-x + e^-2x) / (2 x)],
with sigma_gm = GM_SIGMA_PER_BI * B (the model's convention; the Allan-deviation peak is 0.664 B).
The parameters are chosen so that every regime dominates somewhere in a record a few CPU-seconds long;
the tolerance (10 %) is several standard errors of the fit (spread over seeds ~2-3 %).
"""

from __future__ import annotations

import math

import allantools
import numpy as np
import pytest
from scipy.optimize import nnls

from emulator.sensors.imu import GM_SIGMA_PER_BI, ImuConfig, ImuModel, InertialParams


def static_record(cfg: ImuConfig, seconds: float, fs: float, seed: int) -> dict:
    n = int(seconds * fs)
    model = ImuModel(cfg, seed, 1.0 / fs)
    cols = {
        "t_us": np.arange(n, dtype=np.int64) * int(round(1e6 / fs)),
        "f_body_mps2": np.broadcast_to(np.array([9.8, 0.0, 0.0]), (n, 3)),
        "omega_body_radps": np.broadcast_to(np.array([4.5e-5, 0.0, 5.7e-5]), (n, 3)),
        "omega_dot_body_radps2": np.broadcast_to(np.zeros(3), (n, 3)),
        "cg_from_nose_m": np.broadcast_to(np.array(0.0), (n,)),
        "t_static_k": np.broadcast_to(np.array(298.15), (n,)),
    }
    return model.measure(cols)


def h_gm(x: np.ndarray) -> np.ndarray:
    return (2.0 / x) * (1.0 - (3.0 - 4.0 * np.exp(-x) + np.exp(-2.0 * x)) / (2.0 * x))


def allan(y: np.ndarray, fs: float, taus: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis-averaged overlapping Allan variance of (N, 3) rate data y at `taus`."""
    avs = []
    for j in range(3):
        t, ad, _, _ = allantools.oadev(y[:, j], rate=fs, data_type="freq", taus=taus)
        avs.append(ad**2)
    return t, np.mean(avs, axis=0)


def fit(t: np.ndarray, avar: np.ndarray, tc: float) -> tuple[float, float, float]:
    """Non-negative least squares on relative residuals, each weighted by 1/sqrt(tau) (the relative
    standard error of an Allan variance grows as sqrt(tau / T))."""
    w = 1.0 / np.sqrt(t)
    a = np.stack([1.0 / t, h_gm(t / tc), t / 3.0], axis=1) / avar[:, None] * w[:, None]
    coef, _ = nnls(a, w)
    n2, s2, k2 = coef
    return math.sqrt(n2), math.sqrt(s2) / GM_SIGMA_PER_BI, math.sqrt(k2)


def slope(t, avar, lo, hi):
    m = (t >= lo) & (t <= hi)
    return np.polyfit(np.log(t[m]), 0.5 * np.log(avar[m]), 1)[0]


CASES = {
    # (N, B, Tc, K) per triad; units rad/s or m/s^2 families
    "gyro": (1.0e-3, 1.0e-3, 10.0, 2.1e-4),
    "accel": (2.0e-3, 2.0e-3, 10.0, 4.2e-4),
}


def make_cfg(which: str, fs_div: int = 10) -> ImuConfig:
    n, b, tc, k = CASES[which]
    p = InertialParams(measurement_range=1e6, noise_density=n, bias_instability=b, bias_instability_tau_s=tc, random_walk=k)
    quiet = InertialParams(measurement_range=1e6)
    acc, gyr = (p, quiet) if which == "accel" else (quiet, p)
    return ImuConfig(preset="allan", accel=acc, gyro=gyr, temperature_resolution_degc=0.0, bias_update_divider=fs_div)


def check(which: str, seconds: float, fs: float, seed: int, div: int, t_fit_s: float) -> None:
    n_cfg, b_cfg, tc, k_cfg = CASES[which]
    rec = static_record(make_cfg(which, div), seconds, fs, seed)
    y = rec["gyro_radps"] if which == "gyro" else rec["accel_mps2"]
    y = y - y.mean(axis=0)
    taus = np.unique(np.round(np.logspace(np.log10(1.0 / fs * 2), np.log10(seconds / 8), 40) * fs)) / fs
    t, avar = allan(y, fs, taus)
    m = t >= t_fit_s  # fit where the bias processes (stepped every `div` samples) are resolved
    n_hat, b_hat, k_hat = fit(t[m], avar[m], tc)
    assert abs(n_hat / n_cfg - 1) < 0.10, (which, n_hat, n_cfg)
    assert abs(b_hat / b_cfg - 1) < 0.10, (which, b_hat, b_cfg)
    assert abs(k_hat / k_cfg - 1) < 0.10, (which, k_hat, k_cfg)
    # slopes: -1/2 where white noise dominates, +1/2 where the random walk dominates
    s_white = slope(t, avar, 2.0 / fs, 20.0 / fs)
    model = n_cfg**2 / t + (GM_SIGMA_PER_BI * b_cfg) ** 2 * h_gm(t / tc) + k_cfg**2 * t / 3.0
    assert abs(s_white + 0.5) < 0.06 and abs(s_white - slope(t, model, 2.0 / fs, 20.0 / fs)) < 0.01
    assert abs(slope(t, avar, seconds / 80, seconds / 8) - 0.5) < 0.2
    # one-sided noise-density convention: the Allan deviation at tau = 1 s is about N (white-dominated)
    i1 = int(np.argmin(np.abs(t - 1.0)))
    assert abs(math.sqrt(avar[i1] * t[i1]) / n_cfg - 1) < 0.1


@pytest.mark.parametrize("which", ["gyro", "accel"])
def test_allan_recovers_noise_terms(which):
    # 48 h at 10 Hz (1.7 M samples per axis, ~3 s of CPU): over 8 seeds the spread (1 sigma) of the
    # recovered N, B, K is 0.04 %, 0.6 %, 1.1 %, far inside the 10 % tolerance
    check(which, seconds=48 * 3600.0, fs=10.0, seed=11, div=1, t_fit_s=0.2)


@pytest.mark.slow
@pytest.mark.parametrize("which", ["gyro", "accel"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_allan_recovers_noise_terms_long_100hz(which, seed):
    # the default bias-process stepping (every 10 samples), 24 h at 100 Hz
    check(which, seconds=24 * 3600.0, fs=100.0, seed=seed, div=10, t_fit_s=1.0)
