"""The launch crew's survey of the pad and the launcher, as a measurement with an error.

The estimator is given the pad position (geodetic) and the launcher attitude (rail elevation, azimuth,
roll) as a launch crew measures them: the configured truth of `[launch]` plus a survey error, together
with the survey's 1-sigma (`[launch.survey]`, `sim.config.SurveyConfig`). The error is drawn once per
run from the run seed, on its own stream ``SeedSequence([seed, SURVEY_STREAM])``, independent of the
sensors' streams (``SeedSequence([seed, kind * 100 + instance])``, `emulator.sensors._util`), so adding
or changing a sensor leaves the survey draw alone and vice versa. A configured ``pad_error_ned_m`` /
``launcher_error_deg`` replaces the draw (a known survey mistake).

Pad error: north, east, down metres at the pad (surveyed minus true), turned into geodetic increments
with `pymap3d.ned2geodetic` about the true pad. Launcher error: degrees added to elevation, azimuth and
roll (surveyed minus true); a surveyed elevation is at most 90 deg (a crew reads a vertical rail as 90),
so the recorded elevation error is the clipped one.

`rockethil run`, the offline path (`rockethil.offline`) and the Monte Carlo all take their surveyed site
from `surveyed_site`; `Surveyed.record()` gives the drawn errors as flat ``survey.*`` columns (runs.parquet)
and `Surveyed.as_dict()` the block added to a run's summary.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rockethil.config import RawConfig

#: the survey's stream number in ``SeedSequence([seed, SURVEY_STREAM])`` (sensor streams use 100..499)
SURVEY_STREAM = 9000

Site = tuple[float, float, float]


@dataclass(frozen=True)
class Surveyed:
    """What the estimator is told (surveyed values and their 1-sigma) and the error they carry."""

    pad: Site  # surveyed pad: geodetic lat deg, lon deg, ellipsoidal height m
    pad_sigma_ned_m: Site
    pad_error_ned_m: Site  # surveyed minus true, NED m
    true_pad: Site
    launcher: Site | None  # surveyed elevation, azimuth, roll deg (None: free-flight start)
    launcher_sigma_deg: Site | None
    launcher_error_deg: Site | None  # surveyed minus true, deg (elevation clipped at 90)
    true_launcher: Site | None
    drawn: bool  # False when the configuration gave the error

    def record(self) -> dict[str, float]:
        """Flat result-table columns: ``survey.pad_error_{n,e,d}_m``, ``survey.pad_sigma_{n,e,d}_m``, and
        ``survey.launcher_error_{el,az,roll}_deg`` / ``survey.launcher_sigma_...`` for a rail launch."""
        out = {}
        for k, ax in enumerate("ned"):
            out[f"survey.pad_error_{ax}_m"] = float(self.pad_error_ned_m[k])
            out[f"survey.pad_sigma_{ax}_m"] = float(self.pad_sigma_ned_m[k])
        if self.launcher is not None:
            for k, ax in enumerate(("el", "az", "roll")):
                out[f"survey.launcher_error_{ax}_deg"] = float(self.launcher_error_deg[k])
                out[f"survey.launcher_sigma_{ax}_deg"] = float(self.launcher_sigma_deg[k])
        return out

    def as_dict(self) -> dict:
        """The summary block: what the estimator was told and what the survey error was."""
        return {
            "drawn": self.drawn,
            "pad_surveyed_deg_deg_m": list(self.pad),
            "pad_true_deg_deg_m": list(self.true_pad),
            "pad_sigma_ned_m": list(self.pad_sigma_ned_m),
            "pad_error_ned_m": list(self.pad_error_ned_m),
            "launcher_surveyed_deg": None if self.launcher is None else list(self.launcher),
            "launcher_true_deg": None if self.true_launcher is None else list(self.true_launcher),
            "launcher_sigma_deg": None if self.launcher_sigma_deg is None else list(self.launcher_sigma_deg),
            "launcher_error_deg": None if self.launcher_error_deg is None else list(self.launcher_error_deg),
        }


def survey_rng(seed: int) -> np.random.Generator:
    """The survey's own generator for run seed `seed`."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed) & 0xFFFFFFFFFFFFFFFF, SURVEY_STREAM])))


def draw_errors(survey, seed: int) -> tuple[Site, Site, bool]:
    """(pad error NED m, launcher error deg, drawn) for `survey` (`sim.config.SurveyConfig`) and `seed`:
    sigma * N(0, 1) per axis (six normals, pad first), or the configured errors."""
    z = survey_rng(seed).standard_normal(6)
    pad = tuple(float(s * v) for s, v in zip(survey.pad_sigma_ned_m, z[:3]))
    launcher = tuple(float(s * v) for s, v in zip(survey.launcher_sigma_deg, z[3:]))
    if survey.pad_error_ned_m is not None:
        pad = tuple(float(v) for v in survey.pad_error_ned_m)
    if survey.launcher_error_deg is not None:
        launcher = tuple(float(v) for v in survey.launcher_error_deg)
    drawn = survey.pad_error_ned_m is None or survey.launcher_error_deg is None
    return pad, launcher, drawn  # type: ignore[return-value]


def surveyed_site(raw: RawConfig, seed: int) -> Surveyed:
    """The surveyed pad and launcher of configuration `raw` for run seed `seed` (see the module docstring)."""
    import pymap3d

    from sim.config import load_sim_config

    launch = load_sim_config(raw).launch
    survey = launch.survey
    # the true pad as the estimator takes it: its navigation point (the primary IMU) on the rail
    from rockethil.offline import launch_site

    true_pad = launch_site(raw)[0]
    pad_err, launcher_err, drawn = draw_errors(survey, seed)
    lat, lon, alt = pymap3d.ned2geodetic(*pad_err, *true_pad)
    pad = (float(lat), float(lon), float(alt))
    if launch.free_flight:
        return Surveyed(pad, tuple(survey.pad_sigma_ned_m), pad_err, true_pad, None, None, None, None, drawn)
    true_launcher = (float(launch.elevation_deg), float(launch.azimuth_deg), float(launch.roll_deg))
    el = min(true_launcher[0] + launcher_err[0], 90.0)
    launcher_err = (el - true_launcher[0], launcher_err[1], launcher_err[2])
    surveyed = (el, true_launcher[1] + launcher_err[1], true_launcher[2] + launcher_err[2])
    return Surveyed(pad, tuple(survey.pad_sigma_ned_m), pad_err, true_pad, surveyed,
                    tuple(survey.launcher_sigma_deg), launcher_err, true_launcher, drawn)
