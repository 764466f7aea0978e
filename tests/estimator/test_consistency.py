"""Filter consistency: mean NEES over seeded Monte Carlo runs inside the 95 % chi-square band (slow)."""

import numpy as np
import pytest
from scipy.stats import chi2

import synth
from estimator.pipeline import Estimator, EstimatorOptions
from estimator.summary import NEES_DOF


def nees_of_run(seed: int) -> np.ndarray:
    s = synth.generate(synth.SynthConfig(seed=seed, rail_s=6.0, boost_s=4.0, coast_s=10.0, imu_hz=250.0))
    c = s.cfg
    opt = EstimatorOptions(pad=(c.lat_deg, c.lon_deg, c.alt_m), declination_deg=8.53)
    opt.noise.gps_gm_tau_s = c.gps_gm_tau_s  # the synthetic receiver's correlation time
    est = Estimator(opt)
    for d in s.datagrams:
        est.feed(d)
    tab = est.summary.table()
    return tab[tab[:, 1] > 0.5, 11]  # in flight (the rail constraints are deliberately conservative)


@pytest.mark.slow
def test_mean_nees_over_30_seeded_runs_is_inside_the_95_percent_band():
    """GIVEN 30 independently seeded synthetic flights WHEN the filter runs THEN the 9-dof NEES averaged over
    runs (per epoch, then over the flight after lift-off) lies in [chi2inv(0.025, N n)/N, chi2inv(0.975, N n)/N].

    On the rail the NEES is far below 9: the zero-velocity and pad constraints are given sigmas (2 cm/s, 5 cm)
    larger than the synthetic rail's exact stillness, on purpose (a real pad survey and rail are not exact)."""
    runs = [nees_of_run(seed) for seed in range(30)]
    n = min(len(r) for r in runs)
    a = np.array([r[:n] for r in runs])
    per_epoch = a.mean(axis=0)
    N = len(runs)
    lo, hi = chi2.ppf(0.025, N * NEES_DOF) / N, chi2.ppf(0.975, N * NEES_DOF) / N
    inside = np.mean((per_epoch > lo) & (per_epoch < hi))
    mean = float(per_epoch.mean())
    print(f"mean NEES {mean:.2f} band [{lo:.2f}, {hi:.2f}] epochs inside {inside:.2f}")
    assert lo < mean < hi
