"""The Earth model shared by the simulator, the sensor emulator and the estimator.

- `earthmodel.geodesy`: WGS-84 constants, geodetic <-> ECEF, the NED frame's rotation, radii of
  curvature, quaternion and rotation-matrix helpers, J2 gravitation.
- `earthmodel.atmosphere`: the US Standard Atmosphere 1976 constants and its pressure-altitude
  relation, geometric <-> geopotential height.
- `earthmodel.wmm`: the World Magnetic Model (pygeomag), one loaded coefficient set per year per process.

Every function of `geodesy` and `atmosphere` takes and returns scalars (SI: radians, metres, pascal) and is compiled with numba
(`njit`, no allocation), so the compiled kernels of `sim` and `estimator` call them from their own
compiled code; `.py_func` of each is the same arithmetic in Python (bit-identical: the same IEEE
operations in the same order), and `geodesy.quat_to_dcm9.py_func` applies element-wise to numpy arrays. This package imports
none of `sim`, `emulator`, `estimator` (the estimator never imports `sim`).
"""
