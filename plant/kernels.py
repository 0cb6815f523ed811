"""The compiled plant substep: the numba twin of `Mechanism.step_reference` (plant/rigid_body.py).

One call advances the whole mechanism by one substep on preallocated arrays: strut kinematics and
axial forces (plant/actuator.py's law), wheel-terrain contact (the circle-vs-polyline query done
here rather than by pymunk: a compiled kernel cannot call pymunk, and the terrain is a fixed z(x)
polyline whose segments are cached once), the tyre (plant/tyre.py's law), the linearly implicit
plate/wheel solve (7x7 Cholesky per leg: the matrix `M + dt sum c G^T G` is symmetric positive
definite), the body's Newton-Euler step and the position/orientation update. The drive command
queue and time-outs stay in Python (`ActuatorBank.apply_due`): they are events, not arithmetic;
`substeps` runs the substeps between two events (with the current loop's lag and the strut
sensors' length history) in one call. Every formula, with its equation number, is documented once
in the reference modules; tests/plant/test_kernels.py checks this twin against them on seeded
random and edge states, tests/plant/test_robot.py the loop against one `step` per substep.

Compiled with `hal.jit.kernel` (numba, cache on, no fastmath: IEEE semantics, so a run is
reproducible bit for bit).
"""

from __future__ import annotations

import math

import numpy as np

from hal.jit import kernel
from plant.actuator import lag_into
from plant.geometry import SMALL_ANGLE_T2

# Layout of the constants vector `k` (built by `constants`): one index per parameter.
(
    K_MP, K_IPX, K_IPY, K_IPZ, K_MB, K_IBX, K_IBY, K_IBZ, K_IW, K_RW, K_AXLE, K_G,
    K_PRE, K_KB, K_CB, K_MUD, K_DMU, K_INV_VS2, K_EPS2, K_FLOOR,
    K_LMIN, K_LMAX, K_KES, K_CES,
    K_KT, K_CT, K_MU, K_CRR, K_ROLL_EPS, K_KX, K_KY, K_CX, K_CY, K_SIGX, K_SIGY,
    K_RAMP, K_GAIN, K_TLIM, K_IGAIN,
    K_COUNT,
) = range(40)
# Rows of the per-wheel output array `wout`.
W_FN, W_FT, W_SUPPORT, W_X, W_NZ, W_TZ, W_VT, W_COUNT = range(8)


def constants(params) -> np.ndarray:
    """The constants vector `k` of a `RobotParams` (SI), in the K_* layout."""
    act, st, cp, wh = params.actuator, params.strut, params.contact, params.wheel
    k = np.zeros(K_COUNT)
    k[K_MP] = params.plate_mass_kg
    k[K_IPX:K_IPZ + 1] = params.plate_inertia_kgm2
    k[K_MB] = params.body.mass_kg
    k[K_IBX:K_IBZ + 1] = params.body.inertia_kgm2
    k[K_IW], k[K_RW], k[K_AXLE] = wh.inertia_kgm2, wh.radius_m, wh.axle_offset_m
    k[K_G] = params.gravity_mps2
    k[K_PRE], k[K_KB], k[K_CB] = act.pretension_n, act.brake_stiffness, act.brake_damping
    k[K_MUD] = act.dynamic_friction_coeff
    k[K_DMU] = act.static_friction_coeff - act.dynamic_friction_coeff
    k[K_INV_VS2] = -1.0 / act.stribeck_velocity_mps**2
    k[K_EPS2] = act.friction_reg_velocity_mps**2
    k[K_FLOOR] = act.friction_floor_n
    k[K_LMIN], k[K_LMAX] = st.min_length_m, st.max_length_m
    k[K_KES], k[K_CES] = st.endstop_stiffness, st.endstop_damping
    k[K_KT], k[K_CT], k[K_MU] = cp.tire_stiffness, cp.tire_damping, cp.friction_coeff
    k[K_CRR], k[K_ROLL_EPS] = cp.rolling_resistance_coeff, cp.rolling_reg_velocity_mps
    k[K_KX], k[K_KY] = cp.longitudinal_stiffness, cp.lateral_stiffness
    k[K_CX], k[K_CY] = cp.longitudinal_damping, cp.lateral_damping
    k[K_SIGX], k[K_SIGY] = cp.longitudinal_relaxation_m, cp.lateral_relaxation_m
    k[K_RAMP] = wh.speed_ramp_mps2 / wh.radius_m
    k[K_GAIN], k[K_TLIM] = wh.speed_gain_nm_s_per_rad, wh.wheel_torque_limit_nm
    k[K_IGAIN] = wh.speed_integral_gain_nm_per_rad
    return k


def segments(polylines: list[list[tuple[float, float]]]) -> tuple[np.ndarray, np.ndarray]:
    """Terrain polylines (one per side) as segment arrays (sides, n_max, 4) = (x0, z0, x1, z1)
    and their counts (sides,), for `wheel_contact`.
    """
    n_max = max(len(p) - 1 for p in polylines)
    seg = np.zeros((len(polylines), n_max, 4))
    count = np.zeros(len(polylines), dtype=np.int64)
    for s, pts in enumerate(polylines):
        a = np.asarray(pts, dtype=float)
        seg[s, : len(a) - 1, 0:2] = a[:-1]
        seg[s, : len(a) - 1, 2:4] = a[1:]
        count[s] = len(a) - 1
    return seg, count


@kernel
def wheel_contact(seg, count, ceiling, x, z, r):
    """Deepest contact of a circle (centre x, z, radius r) with a z(x) polyline (m).

    Returns (depth m, nx, nz): the unit normal out of the ground; (0, 0, 1) out of contact. As
    pymunk's circle-vs-segment query: per segment the closest point; the deepest one wins.
    """
    if z - r > ceiling:
        return 0.0, 0.0, 1.0
    lo, hi = 0, count  # first segment whose end is at or right of x - r (x1 non-decreasing)
    while lo < hi:
        mid = (lo + hi) // 2
        if seg[mid, 2] < x - r:
            lo = mid + 1
        else:
            hi = mid
    best, bnx, bnz = 0.0, 0.0, 1.0
    i = lo
    while i < count and seg[i, 0] <= x + r:
        x0, z0, x1, z1 = seg[i, 0], seg[i, 1], seg[i, 2], seg[i, 3]
        ex, ez = x1 - x0, z1 - z0
        t = ((x - x0) * ex + (z - z0) * ez) / (ex * ex + ez * ez)
        t = min(max(t, 0.0), 1.0)
        dx, dz = x - (x0 + t * ex), z - (z0 + t * ez)
        dist = math.sqrt(dx * dx + dz * dz)
        if r - dist > best and dist > 0.0:
            best, bnx, bnz = r - dist, dx / dist, dz / dist
        i += 1
    return best, bnx, bnz


@kernel
def _tyre_rows(k, zx, zy, ux, uy, v_roll, fn, dt):
    """plant/tyre.py `rows`."""
    ax = 1.0 / (1.0 + dt * abs(v_roll) / k[K_SIGX])
    ay = 1.0 / (1.0 + dt * abs(v_roll) / k[K_SIGY])
    fx = ax * k[K_KX] * zx + k[K_CX] * (ax - 1.0) * zx / dt
    fy = ay * k[K_KY] * zy + k[K_CY] * (ay - 1.0) * zy / dt
    cx = ax * (k[K_KX] * dt + k[K_CX])
    cy = ay * (k[K_KY] * dt + k[K_CY])
    tx, ty = fx - cx * ux, fy - cy * uy
    limit = k[K_MU] * fn
    if limit <= 0.0:
        return 0.0, 0.0, 0.0, 0.0, True
    mag = math.sqrt(tx * tx + ty * ty)
    if mag <= limit:
        return fx, fy, cx, cy, False
    return limit * tx / mag, limit * ty / mag, 0.0, 0.0, True


@kernel
def _tyre_update(k, zx, zy, ux, uy, force_x, force_y, sliding, v_roll, fn, dt):
    """plant/tyre.py `update`."""
    if sliding:
        zx, zy = force_x / k[K_KX], force_y / k[K_KY]
    else:
        zx = (zx - dt * ux) / (1.0 + dt * abs(v_roll) / k[K_SIGX])
        zy = (zy - dt * uy) / (1.0 + dt * abs(v_roll) / k[K_SIGY])
    limit = k[K_MU] * fn
    mag = math.hypot(k[K_KX] * zx, k[K_KY] * zy)
    if mag > limit:
        s = limit / mag
        zx, zy = zx * s, zy * s
    return zx, zy


@kernel
def _axial(k, lengths, rates, mode, hold, motor, f, c):
    """plant/actuator.py `ActuatorBank.axial` into f, c (n, 6) (the rows' first six columns)."""
    n = lengths.shape[0]
    for i in range(n):
        for j in range(6):
            fm = motor[i, j]
            length = lengths[i, j]
            fij = fm - k[K_PRE]
            if mode[i, j] == 0:
                fij -= k[K_KB] * (length - hold[i, j])
                cij = k[K_CB]
            else:
                v2 = rates[i, j] * rates[i, j]
                f_c = abs(fm) * (k[K_MUD] + k[K_DMU] * math.exp(v2 * k[K_INV_VS2]))
                cij = (f_c + k[K_FLOOR]) / math.sqrt(v2 + k[K_EPS2])
            lo = max(k[K_LMIN] - length, 0.0)
            hi = max(length - k[K_LMAX], 0.0)
            if lo > 0.0 or hi > 0.0:
                fij += k[K_KES] * (lo - hi)
                cij += k[K_CES]
            f[i, j] = fij
            c[i, j] = cij


@kernel
def _cholesky_solve(a, b, x):
    """Solve a x = b for one symmetric positive definite (m, m) a (overwritten by its factor)."""
    m = a.shape[0]
    for j in range(m):
        s = a[j, j]
        for p in range(j):
            s -= a[j, p] * a[j, p]
        d = math.sqrt(s)
        a[j, j] = d
        for i in range(j + 1, m):
            s = a[i, j]
            for p in range(j):
                s -= a[i, p] * a[j, p]
            a[i, j] = s / d
    for i in range(m):
        s = b[i]
        for p in range(i):
            s -= a[i, p] * x[p]
        x[i] = s / a[i, i]
    for i in range(m - 1, -1, -1):
        s = x[i]
        for p in range(i + 1, m):
            s -= a[p, i] * x[p]
        x[i] = s / a[i, i]


@kernel
def _rotate(rmat, wx, wy, wz, dt, small):
    """rmat <- exp([w dt]x) rmat (Rodrigues, plant/geometry.py `rotvec_matrix`)."""
    px, py, pz = wx * dt, wy * dt, wz * dt
    t2 = px * px + py * py + pz * pz
    if small:
        a = 1.0 - t2 * (1.0 / 6.0)
        b = 0.5 - t2 * (1.0 / 24.0)
    elif t2 > 0.0:
        t = math.sqrt(t2)
        a = math.sin(t) / t
        b = (1.0 - math.cos(t)) / t2
    else:
        a, b = 1.0, 0.5
    # E = I + a K + b K^2 with K = [phi]x; K^2 = phi phi^T - t2 I
    e00 = 1.0 + b * (px * px - t2)
    e11 = 1.0 + b * (py * py - t2)
    e22 = 1.0 + b * (pz * pz - t2)
    e01, e10 = -a * pz + b * px * py, a * pz + b * px * py
    e02, e20 = a * py + b * px * pz, -a * py + b * px * pz
    e12, e21 = -a * px + b * py * pz, a * px + b * py * pz
    for j in range(3):
        r0, r1, r2 = rmat[0, j], rmat[1, j], rmat[2, j]
        rmat[0, j] = e00 * r0 + e01 * r1 + e02 * r2
        rmat[1, j] = e10 * r0 + e11 * r1 + e12 * r2
        rmat[2, j] = e20 * r0 + e21 * r1 + e22 * r2


@kernel
def kinematics(fixed_base, a_body, b, pos, rot, nu, body, gt, bias, lengths, rates):
    """`Mechanism.kinematics`: strut lengths, Jacobian columns gt[:, :, :6], body bias, rates."""
    n = a_body.shape[0]
    nb = n
    for i in range(n):
        for j in range(6):
            a0, a1, a2 = a_body[i, j, 0], a_body[i, j, 1], a_body[i, j, 2]
            b0, b1, b2 = b[j, 0], b[j, 1], b[j, 2]
            ra0 = rot[nb, 0, 0] * a0 + rot[nb, 0, 1] * a1 + rot[nb, 0, 2] * a2
            ra1 = rot[nb, 1, 0] * a0 + rot[nb, 1, 1] * a1 + rot[nb, 1, 2] * a2
            ra2 = rot[nb, 2, 0] * a0 + rot[nb, 2, 1] * a1 + rot[nb, 2, 2] * a2
            rb0 = rot[i, 0, 0] * b0 + rot[i, 0, 1] * b1 + rot[i, 0, 2] * b2
            rb1 = rot[i, 1, 0] * b0 + rot[i, 1, 1] * b1 + rot[i, 1, 2] * b2
            rb2 = rot[i, 2, 0] * b0 + rot[i, 2, 1] * b1 + rot[i, 2, 2] * b2
            lx = rb0 - ra0 + pos[i, 0] - pos[nb, 0]
            ly = rb1 - ra1 + pos[i, 1] - pos[nb, 1]
            lz = rb2 - ra2 + pos[i, 2] - pos[nb, 2]
            length = math.sqrt(lx * lx + ly * ly + lz * lz)
            sx, sy, sz = lx / length, ly / length, lz / length
            lengths[i, j] = length
            gt[i, 0, j], gt[i, 1, j], gt[i, 2, j] = sx, sy, sz
            gt[i, 3, j] = rb1 * sz - rb2 * sy
            gt[i, 4, j] = rb2 * sx - rb0 * sz
            gt[i, 5, j] = rb0 * sy - rb1 * sx
            rate = 0.0
            for c in range(6):
                rate += nu[i, c] * gt[i, c, j]
            if not fixed_base:
                wx, wy, wz = body[1, 0], body[1, 1], body[1, 2]
                vx = wy * ra2 - wz * ra1 + body[0, 0]
                vy = wz * ra0 - wx * ra2 + body[0, 1]
                vz = wx * ra1 - wy * ra0 + body[0, 2]
                bij = -(sx * vx + sy * vy + sz * vz)
                bias[i, j] = bij
                rate += bij
            rates[i, j] = rate


@kernel
def drive_torque(k, w_ref, spin, integral, dt):
    """plant/contact.py `drive_torque`: the PI speed loop's (torque, next integrator), N m."""
    lim = k[K_TLIM]
    e = w_ref - spin
    u = k[K_GAIN] * e + integral
    tau = min(max(u, -lim), lim)
    if u == tau:
        integral = min(max(integral + k[K_IGAIN] * e * dt, -lim), lim)
    return tau, integral


@kernel
def _contact_rows(k, dt, seg, count, ceiling, sides, pos, rot, nu, tyre_z, omega, drive_i, gt,
                  frow, crow, q, wout, sliding):
    """`Mechanism._contact_rows`: normal force into q; tyre and rolling rows 6..8."""
    n = pos.shape[0] - 1
    r = k[K_RW]
    ramp = k[K_RAMP] * dt
    omega[1] += min(max(omega[0] - omega[1], -ramp), ramp)
    w_ref = omega[1]
    for i in range(n):
        off = k[K_AXLE]
        ax = pos[i, 0] - off * rot[i, 0, 2]
        ay = pos[i, 1] - off * rot[i, 1, 2]
        az = pos[i, 2] - off * rot[i, 2, 2]
        s = sides[i]
        d, nx, nz = wheel_contact(seg[s], count[s], ceiling[s], ax, az, r)
        vx, vy, vz, wx, wy, wz, ww = nu[i, 0], nu[i, 1], nu[i, 2], nu[i, 3], nu[i, 4], nu[i, 5], \
            nu[i, 6]
        cx, cy, cz = ax - (r - d) * nx, ay, az - (r - d) * nz
        rx, ry, rz = cx - pos[i, 0], cy - pos[i, 1], cz - pos[i, 2]
        rn0, rn1, rn2 = ry * nz, rz * nx - rx * nz, -ry * nx
        rt0, rt1, rt2 = -ry * nx, rz * nz + rx * nx, -ry * nz
        ry0, ry2 = -rz, rx
        v_n = nx * vx + nz * vz + rn0 * wx + rn1 * wy + rn2 * wz
        v_t = nz * vx - nx * vz + rt0 * wx + rt1 * wy + rt2 * wz
        v_y = vy + ry0 * wx + ry2 * wz
        fn = 0.0
        if d > 0.0:
            fn = max(k[K_KT] * d + k[K_CT] * (-v_n), 0.0)
        spin = ww - wy
        f_x, f_y, c_x, c_y, slide = _tyre_rows(k, tyre_z[i, 0], tyre_z[i, 1], v_t - r * spin, v_y,
                                                v_t, fn, dt)
        sliding[i] = slide
        roll = r * spin
        c_roll = k[K_CRR] * fn / math.sqrt(roll * roll + k[K_ROLL_EPS] * k[K_ROLL_EPS])
        tau, drive_i[i] = drive_torque(k, w_ref, spin, drive_i[i], dt)
        q[i, 0] += fn * nx
        q[i, 2] += fn * nz
        q[i, 3] += fn * rn0
        q[i, 4] += fn * rn1 - tau
        q[i, 5] += fn * rn2
        q[i, 6] += tau
        gt[i, 0, 6], gt[i, 1, 6], gt[i, 2, 6] = nz, 0.0, -nx
        gt[i, 3, 6], gt[i, 4, 6], gt[i, 5, 6], gt[i, 6, 6] = rt0, rt1 + r, rt2, -r
        gt[i, 0, 7], gt[i, 1, 7], gt[i, 2, 7] = 0.0, 1.0, 0.0
        gt[i, 3, 7], gt[i, 4, 7], gt[i, 5, 7], gt[i, 6, 7] = ry0, 0.0, ry2, 0.0
        for c in range(7):
            gt[i, c, 8] = 0.0
        gt[i, 4, 8], gt[i, 6, 8] = -r, r
        crow[i, 6], crow[i, 7], crow[i, 8] = c_x, c_y, c_roll
        frow[i, 6], frow[i, 7], frow[i, 8] = f_x, f_y, 0.0
        wout[W_FN, i] = fn
        wout[W_X, i] = cx
        wout[W_NZ, i] = nz
        wout[W_TZ, i] = -nx
        wout[W_VT, i] = v_t


@kernel
def substep(dt, k, fixed_base, a_body, b, seg, count, ceiling, sides,
            pos, rot, nu, body, theta, gt, bias, lengths, rates, tyre_z, omega, drive_i,
            mode, hold, motor, f_strut, wout, work):
    """`Mechanism.step_reference` after `ActuatorBank.update`: one substep, in place.

    State: pos (n+1, 3), rot (n+1, 3, 3), nu (n, 7), body (3, 3) = body v, omega, accel, theta (n),
    gt (n, 7, rows) and bias (n, rows) the rows, lengths/rates (n, 6), tyre_z (n, 2), omega (2) =
    wheel speed target and ramped reference, drive_i (n) the wheel drives' speed-loop integrators
    (N m); drives mode/hold/motor (n, 6). Outputs: f_strut (n, 6),
    wout (W_COUNT, n). `work` (n, rows + 24) is scratch. seg/count/ceiling/sides: terrain
    (`segments`) and each leg's side; `count` empty = no contact (the rig).
    """
    n = nu.shape[0]
    rows = gt.shape[2]
    contact = rows > 6
    frow = work[:, 0:rows]
    crow = work[:, rows:2 * rows]
    q = work[:, 2 * rows:2 * rows + 7]
    mnu = work[:, 2 * rows + 7:2 * rows + 14]
    slide = np.zeros(n, dtype=np.bool_)
    _axial(k, lengths, rates, mode, hold, motor, frow[:, 0:6], crow[:, 0:6])
    m_p = k[K_MP]
    a_mat = np.empty((7, 7))
    rhs = np.empty(7)
    x = np.empty(7)
    iws = np.empty((n, 3, 3))
    for i in range(n):
        iw = iws[i]
        for r1 in range(3):
            for r2 in range(3):
                iw[r1, r2] = (rot[i, r1, 0] * k[K_IPX] * rot[i, r2, 0]
                              + rot[i, r1, 1] * k[K_IPY] * rot[i, r2, 1]
                              + rot[i, r1, 2] * k[K_IPZ] * rot[i, r2, 2])
        for c in range(3):
            mnu[i, c] = m_p * nu[i, c]
            mnu[i, 3 + c] = iw[c, 0] * nu[i, 3] + iw[c, 1] * nu[i, 4] + iw[c, 2] * nu[i, 5]
        mnu[i, 6] = k[K_IW] * nu[i, 6]
        q[i, 0], q[i, 1], q[i, 2] = 0.0, 0.0, -m_p * k[K_G]
        w0, w1, w2 = nu[i, 3], nu[i, 4], nu[i, 5]
        h0, h1, h2 = mnu[i, 3], mnu[i, 4], mnu[i, 5]
        q[i, 3] = -(w1 * h2 - w2 * h1)
        q[i, 4] = -(w2 * h0 - w0 * h2)
        q[i, 5] = -(w0 * h1 - w1 * h0)
        q[i, 6] = 0.0
    if contact:
        _contact_rows(k, dt, seg, count, ceiling, sides, pos, rot, nu, tyre_z, omega, drive_i, gt,
                      frow, crow, q, wout, slide)
    nu_new = np.empty((n, 7))
    u_row = np.empty((n, rows))
    for i in range(n):
        for r1 in range(7):
            for r2 in range(7):
                s = 0.0
                for j in range(rows):
                    s += gt[i, r1, j] * crow[i, j] * gt[i, r2, j]
                a_mat[r1, r2] = dt * s
            s = 0.0
            for j in range(rows):
                s += gt[i, r1, j] * (frow[i, j] - crow[i, j] * bias[i, j])
            rhs[r1] = mnu[i, r1] + dt * (q[i, r1] + s)
        for r1 in range(3):
            a_mat[r1, r1] += m_p
            for r2 in range(3):
                a_mat[3 + r1, 3 + r2] += iws[i, r1, r2]
        a_mat[6, 6] += k[K_IW]
        _cholesky_solve(a_mat, rhs, x)
        for r1 in range(7):
            nu_new[i, r1] = x[r1]
        for j in range(rows):
            s = bias[i, j]
            for r1 in range(7):
                s += gt[i, r1, j] * x[r1]
            u_row[i, j] = s
            frow[i, j] = frow[i, j] - crow[i, j] * s  # now the row force
        for j in range(6):
            f_strut[i, j] = frow[i, j]
    if contact:
        for i in range(n):
            ft = frow[i, 6]
            wout[W_FT, i] = ft
            wout[W_SUPPORT, i] = wout[W_FN, i] * wout[W_NZ, i] + ft * wout[W_TZ, i]
            zx, zy = _tyre_update(k, tyre_z[i, 0], tyre_z[i, 1], u_row[i, 6], u_row[i, 7],
                                  frow[i, 6], frow[i, 7], slide[i], wout[W_VT, i],
                                  wout[W_FN, i], dt)
            tyre_z[i, 0], tyre_z[i, 1] = zx, zy
    if not fixed_base:
        _body_step(k, dt, pos, rot, body, gt, f_strut)
    small = True
    for i in range(n):
        t2 = (nu_new[i, 3] ** 2 + nu_new[i, 4] ** 2 + nu_new[i, 5] ** 2) * dt * dt
        small = small and t2 < SMALL_ANGLE_T2
    if not fixed_base:
        small = small and (body[1, 0] ** 2 + body[1, 1] ** 2 + body[1, 2] ** 2) * dt * dt \
            < SMALL_ANGLE_T2
    for i in range(n):
        for c in range(7):
            nu[i, c] = nu_new[i, c]
        for c in range(3):
            pos[i, c] += dt * nu[i, c]
        _rotate(rot[i], nu[i, 3], nu[i, 4], nu[i, 5], dt, small)
        theta[i] += dt * nu[i, 6]
    if not fixed_base:
        for c in range(3):
            pos[n, c] += dt * body[0, c]
        _rotate(rot[n], body[1, 0], body[1, 1], body[1, 2], dt, small)
    kinematics(fixed_base, a_body, b, pos, rot, nu, body, gt, bias, lengths, rates)


@kernel
def substeps(n_steps, alpha, target, ring, ring_at, dt, k, fixed_base, a_body, b, seg, count,
             ceiling, sides, pos, rot, nu, body, theta, gt, bias, lengths, rates, tyre_z, omega,
             drive_i, mode, hold, motor, f_strut, wout, work):
    """`n_steps` substeps without drive events, in place: each advances the current loop's lag
    (`actuator.lag_into`, factor `alpha` toward `target`), runs `substep` and records the strut
    lengths in ring row `ring_at` (then the next row, cyclically: the strut sensors' history).
    The plant's substep loop in one call; returns the next ring row."""
    rows = ring.shape[0]
    for _ in range(n_steps):
        lag_into(motor, target, alpha)
        substep(dt, k, fixed_base, a_body, b, seg, count, ceiling, sides, pos, rot, nu, body,
                theta, gt, bias, lengths, rates, tyre_z, omega, drive_i, mode, hold, motor, f_strut,
                wout, work)
        ring[ring_at] = lengths
        ring_at = (ring_at + 1) % rows
    return ring_at


@kernel
def _body_step(k, dt, pos, rot, body, gt, f_strut):
    """`Mechanism._body_step`: the body's Newton-Euler step from the struts' plate wrenches."""
    n = f_strut.shape[0]
    fx = fy = fz = tx = ty = tz = 0.0
    for i in range(n):
        w0 = w1 = w2 = w3 = w4 = w5 = 0.0
        for j in range(6):
            f = f_strut[i, j]
            w0 += gt[i, 0, j] * f
            w1 += gt[i, 1, j] * f
            w2 += gt[i, 2, j] * f
            w3 += gt[i, 3, j] * f
            w4 += gt[i, 4, j] * f
            w5 += gt[i, 5, j] * f
        dx, dy, dz = pos[i, 0] - pos[n, 0], pos[i, 1] - pos[n, 1], pos[i, 2] - pos[n, 2]
        fx -= w0
        fy -= w1
        fz -= w2
        tx -= dy * w2 - dz * w1 + w3
        ty -= dz * w0 - dx * w2 + w4
        tz -= dx * w1 - dy * w0 + w5
    m = k[K_MB]
    rb = rot[n]
    wx, wy, wz = body[1, 0], body[1, 1], body[1, 2]
    bx = rb[0, 0] * wx + rb[1, 0] * wy + rb[2, 0] * wz
    by = rb[0, 1] * wx + rb[1, 1] * wy + rb[2, 1] * wz
    bz = rb[0, 2] * wx + rb[1, 2] * wy + rb[2, 2] * wz
    qx = rb[0, 0] * tx + rb[1, 0] * ty + rb[2, 0] * tz
    qy = rb[0, 1] * tx + rb[1, 1] * ty + rb[2, 1] * tz
    qz = rb[0, 2] * tx + rb[1, 2] * ty + rb[2, 2] * tz
    ix, iy, iz = k[K_IBX], k[K_IBY], k[K_IBZ]
    ax = (qx - (iz - iy) * by * bz) / ix
    ay = (qy - (ix - iz) * bz * bx) / iy
    az = (qz - (iy - ix) * bx * by) / iz
    body[2, 0], body[2, 1], body[2, 2] = fx / m, fy / m, fz / m - k[K_G]
    for c in range(3):
        body[0, c] += dt * body[2, c]
    body[1, 0] = wx + dt * (rb[0, 0] * ax + rb[0, 1] * ay + rb[0, 2] * az)
    body[1, 1] = wy + dt * (rb[1, 0] * ax + rb[1, 1] * ay + rb[1, 2] * az)
    body[1, 2] = wz + dt * (rb[2, 0] * ax + rb[2, 1] * ay + rb[2, 2] * az)
