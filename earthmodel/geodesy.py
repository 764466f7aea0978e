"""WGS-84 geodesy and frame rotations: geodetic <-> ECEF, the NED frame, quaternions, J2 gravitation.

Frames: ECEF (z the spin axis, x through the Greenwich meridian), the local NED frame at a geodetic
point (north, east, down along the ellipsoid normal), body frames by Hamilton quaternions
q = [w, x, y, z] with v_to = q v_from q^-1 (Sola 2017, "Quaternion kinematics for the error-state
Kalman filter"; the matrix of eq. 115). The ellipsoid is given by its semi-major axis `a` and
flattening `f` (or e^2 = f (2 - f)), so the round-Earth models (f = 0) use the same functions.
Constants: NIMA TR8350.2 (WGS-84), J2 as in NASA/TM-2015-218675 (the NESC check-cases).
Checked against pymap3d in tests/earthmodel/test_earthmodel.py.
"""

from __future__ import annotations

import math

from earthmodel._jit import jit

WGS84_A_M = 6378137.0  # semi-major axis, m
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)  # semi-minor axis, m
GM_M3PS2 = 3.986004418e14  # Earth's gravitational parameter, m^3/s^2
J2_WGS84 = 1.08262982e-3  # second zonal harmonic (unnormalised)
OMEGA_EARTH_RADPS = 7.292115e-5  # Earth rotation rate, rad/s


# ---------------------------------------------------------------------- quaternions and rotation matrices
@jit(inline="always")
def quat_mul(a0, a1, a2, a3, b0, b1, b2, b3):
    """Hamilton product a * b of quaternions [w, x, y, z]."""
    return (
        a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
        a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
        a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
        a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
    )


@jit(inline="always")
def quat_to_dcm9(q0, q1, q2, q3):
    """The 9 elements (row-major) of the rotation matrix C of unit quaternion q: v_to = C v_from
    (Sola 2017, eq. 115). `.py_func` takes numpy arrays of quaternion components too."""
    return (
        q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3,
        2.0 * (q1 * q2 - q0 * q3),
        2.0 * (q1 * q3 + q0 * q2),
        2.0 * (q1 * q2 + q0 * q3),
        q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3,
        2.0 * (q2 * q3 - q0 * q1),
        2.0 * (q1 * q3 - q0 * q2),
        2.0 * (q2 * q3 + q0 * q1),
        q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3,
    )


@jit
def quat_to_dcm(q0, q1, q2, q3, C):
    """Fill C (9, row-major) with the rotation matrix of unit quaternion q: v_to = C v_from."""
    C[0], C[1], C[2], C[3], C[4], C[5], C[6], C[7], C[8] = quat_to_dcm9(q0, q1, q2, q3)


@jit(inline="always")
def euler321_to_quat(roll, pitch, yaw):
    """Quaternion [w, x, y, z] (body to NED) of 3-2-1 Euler angles rad: yaw about z, then pitch about the
    new y, then roll about the new x (Diebel 2006, "Representing attitude", eq. 290)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


@jit(inline="always")
def quat_to_euler321(q0, q1, q2, q3):
    """(roll, pitch, yaw) rad, 3-2-1, of the unit quaternion [w, x, y, z] (body to NED); the sine of the
    pitch is clamped to [-1, 1] (Diebel 2006, eq. 290 inverted)."""
    return (
        math.atan2(2.0 * (q0 * q1 + q2 * q3), 1.0 - 2.0 * (q1 * q1 + q2 * q2)),
        math.asin(min(max(2.0 * (q0 * q2 - q3 * q1), -1.0), 1.0)),
        math.atan2(2.0 * (q0 * q3 + q1 * q2), 1.0 - 2.0 * (q2 * q2 + q3 * q3)),
    )


@jit(inline="always")
def dcm_to_quat(C, o):
    """Unit quaternion [w, x, y, z] with w >= 0 of the rotation matrix C[o:o + 9] (row-major,
    v_to = C v_from; the inverse of `quat_to_dcm`). Shepperd's method: the largest of 4w^2, 4x^2,
    4y^2, 4z^2 is taken from the diagonal, the others from the off-diagonal sums and differences."""
    c00 = C[o]
    c11 = C[o + 4]
    c22 = C[o + 8]
    tr = c00 + c11 + c22
    if tr >= c00 and tr >= c11 and tr >= c22:
        w4 = 2.0 * math.sqrt(1.0 + tr)  # 4 w
        k = 1.0 / w4
        q0 = 0.25 * w4
        q1 = (C[o + 7] - C[o + 5]) * k
        q2 = (C[o + 2] - C[o + 6]) * k
        q3 = (C[o + 3] - C[o + 1]) * k
    elif c00 >= c11 and c00 >= c22:
        x4 = 2.0 * math.sqrt(1.0 + 2.0 * c00 - tr)
        k = 1.0 / x4
        q0 = (C[o + 7] - C[o + 5]) * k
        q1 = 0.25 * x4
        q2 = (C[o + 1] + C[o + 3]) * k
        q3 = (C[o + 2] + C[o + 6]) * k
    elif c11 >= c22:
        y4 = 2.0 * math.sqrt(1.0 + 2.0 * c11 - tr)
        k = 1.0 / y4
        q0 = (C[o + 2] - C[o + 6]) * k
        q1 = (C[o + 1] + C[o + 3]) * k
        q2 = 0.25 * y4
        q3 = (C[o + 5] + C[o + 7]) * k
    else:
        z4 = 2.0 * math.sqrt(1.0 + 2.0 * c22 - tr)
        k = 1.0 / z4
        q0 = (C[o + 3] - C[o + 1]) * k
        q1 = (C[o + 2] + C[o + 6]) * k
        q2 = (C[o + 5] + C[o + 7]) * k
        q3 = 0.25 * z4
    if q0 < 0.0:
        return -q0, -q1, -q2, -q3
    return q0, q1, q2, q3


# ---------------------------------------------------------------------- the NED frame
@jit(inline="always")
def c_ecef_to_ned9(sl, cl, so, co):
    """The 9 elements (row-major) of C with v_ned = C v_ecef at the point with sin/cos of latitude
    (sl, cl) and longitude (so, co); its rows are the north, east and down unit vectors in ECEF."""
    return -sl * co, -sl * so, cl, -so, co, 0.0, -cl * co, -cl * so, -sl


@jit(inline="always")
def ecef_to_ned(sl, cl, so, co, x, y, z):
    """v_ned = C v_ecef of the vector (x, y, z) ECEF axes at the point of `c_ecef_to_ned9` (as
    pymap3d.ecef2ned for a difference of positions)."""
    return -sl * co * x - sl * so * y + cl * z, -so * x + co * y, -cl * co * x - cl * so * y - sl * z


@jit
def q_ned_to_ecef(lat, lon):
    """Quaternion of the NED-to-ECEF rotation at (lat, lon) rad: Rz(lon) * Ry(-lat - pi/2)."""
    hz = 0.5 * lon
    hy = 0.5 * (-lat - 0.5 * math.pi)
    return quat_mul(math.cos(hz), 0.0, 0.0, math.sin(hz), math.cos(hy), 0.0, math.sin(hy), 0.0)


@jit
def q_ned_to_ecef_sc(sl, cl, so, co):
    """`q_ned_to_ecef` from sin/cos of latitude and longitude (half-angle formulas, no trig calls).

    q = qz(lon) * qy(-lat - pi/2); lon/2 in (-pi/2, pi/2] so cos(lon/2) >= 0; the half angle of the
    y rotation lies in [-pi/2, 0] so its cosine is >= 0 and its sine <= 0. Each pair uses the
    formula that does not cancel.
    """
    if co >= 0.0:
        cz = math.sqrt(0.5 * (1.0 + co))
        sz = so / (2.0 * cz)
    else:
        sz = math.sqrt(0.5 * (1.0 - co))
        if so < 0.0:
            sz = -sz
        cz = so / (2.0 * sz)
    if sl >= 0.0:
        sy = -math.sqrt(0.5 * (1.0 + sl))
        cy = -cl / (2.0 * sy)
    else:
        cy = math.sqrt(0.5 * (1.0 - sl))
        sy = -cl / (2.0 * cy)
    return quat_mul(cz, 0.0, 0.0, sz, cy, 0.0, sy, 0.0)


# ---------------------------------------------------------------------- geodetic <-> ECEF
@jit(inline="always")
def radii_of_curvature(a, e2, sl):
    """(N, M): prime-vertical and meridian radii of curvature (m) at the latitude with sine sl,
    N = a / sqrt(1 - e^2 sin^2 lat), M = N (1 - e^2) / (1 - e^2 sin^2 lat) (NIMA TR8350.2 eq. 4-15,
    4-18)."""
    w2 = 1.0 - e2 * sl * sl
    rn = a / math.sqrt(w2)
    return rn, rn * (1.0 - e2) / w2


@jit(inline="always")
def geodetic_to_ecef(a, e2, lat, lon, h):
    """Geodetic (lat, lon rad, h m above the ellipsoid a, e2) -> ECEF (x, y, z) m (TR8350.2 eq. 4-14)."""
    s = math.sin(lat)
    c = math.cos(lat)
    rn = a / math.sqrt(1.0 - e2 * s * s)
    return (rn + h) * c * math.cos(lon), (rn + h) * c * math.sin(lon), (rn * (1.0 - e2) + h) * s


@jit(inline="always")
def geodetic_sc(a, f, x, y, z):
    """ECEF (m) -> (h m, sin lat, cos lat, sin lon, cos lon) on the ellipsoid (a, f).

    Ellipsoid: Bowring's (1976) formula iterated twice from the reduced-latitude guess (sub-micrometre
    in height, ~1e-15 rad in latitude below 100 km; tests compare with pymap3d.ecef2geodetic), then
    h = p cos(lat) + z sin(lat) - a sqrt(1 - e^2 sin^2 lat). Sphere (f == 0): geocentric latitude and
    h = |r| - a. No trigonometric calls: the angles themselves are `ecef_to_geodetic`.
    """
    p2 = x * x + y * y
    p = math.sqrt(p2)
    if p > 0.0:
        co = x / p
        so = y / p
    else:
        co = 1.0
        so = 0.0
    if f == 0.0:
        r = math.sqrt(p2 + z * z)
        return r - a, z / r, p / r, so, co
    b = a * (1.0 - f)
    e2 = f * (2.0 - f)
    ep2 = e2 / ((1.0 - f) * (1.0 - f))
    if p < 1e-9 * a:  # on the polar axis
        return abs(z) - b, (1.0 if z >= 0.0 else -1.0), 0.0, so, co
    # reduced latitude guess tan(beta) = (a z) / (b p)
    tb = (a * z) / (b * p)
    cb = 1.0 / math.sqrt(1.0 + tb * tb)
    sb = tb * cb
    num = z + ep2 * b * sb * sb * sb
    den = p - e2 * a * cb * cb * cb
    # second iteration: tan(beta) = (1 - f) tan(lat)
    tb = (1.0 - f) * num / den
    cb = 1.0 / math.sqrt(1.0 + tb * tb)
    sb = tb * cb
    num = z + ep2 * b * sb * sb * sb
    den = p - e2 * a * cb * cb * cb
    rr = math.sqrt(num * num + den * den)
    sl = num / rr
    cl = den / rr
    return p * cl + z * sl - a * math.sqrt(1.0 - e2 * sl * sl), sl, cl, so, co


@jit
def ecef_to_geodetic(a, f, x, y, z):
    """ECEF (m) -> (lat rad, lon rad, h m) on the ellipsoid (a, f) (see `geodetic_sc`)."""
    h, sl, cl, so, co = geodetic_sc(a, f, x, y, z)
    return math.atan2(sl, cl), math.atan2(so, co), h


# ---------------------------------------------------------------------- gravitation
@jit(inline="always")
def gravitation_j2(gm, j2, a, x, y, z):
    """Gravitation (m/s^2, no centrifugal term) at (x, y, z) m in Earth-centred axes (z = spin axis).

    Inverse square plus the J2 zonal term (NESC TM-2015-218675, WGS-84 J2 model; Groves 2013 eq. 2.142):
      g_x = -GM x / r^3 [1 + 3/2 J2 (a/r)^2 (1 - 5 z^2/r^2)],  g_y likewise,
      g_z = -GM z / r^3 [1 + 3/2 J2 (a/r)^2 (3 - 5 z^2/r^2)].
    The field is symmetric about z, so ECI coordinates may be used directly.
    """
    r2 = x * x + y * y + z * z
    ir2 = 1.0 / r2
    k = -gm * ir2 / math.sqrt(r2)
    j = 1.5 * j2 * a * a * ir2
    zz = 5.0 * z * z * ir2
    kxy = k * (1.0 + j * (1.0 - zz))
    return kxy * x, kxy * y, k * (1.0 + j * (3.0 - zz)) * z
