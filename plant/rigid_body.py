"""Rigid-body dynamics of the robot: body (6 DOF), n_legs plates with wheel groups (6 DOF each),
wheel spins.

Integrator (one fixed substep dt), written down in the order it runs:

1. Kinematics of the current state are cached from the previous substep: strut vectors between the
   base joints (on the body) and the plate joints (on the plates), lengths L, unit vectors s, rates
   L_dot.
2. Forces. Every force is split into an explicit part and, where it depends on a velocity, a damper
   `-c * u` along a "row" `u = G nu + b` of the leg's generalised velocity nu = (v_p, omega_p,
   omega_w)
   (world frame; b = the body's share, taken at its old velocity). Rows: the 6 struts
   (G = [s ; (R b_i) x s ; 0], paper Eq. 10's Jacobian columns), and for a wheel in contact the
   longitudinal slip, lateral slip and rolling speed.
3. Plates and wheels: linearly implicit Euler in the dampers, explicit in everything else:
   `(M + dt sum c G^T G) nu' = M nu + dt (Q + sum G^T (f - c b))`, one 7x7 solve per leg (batched).
   The stiff velocity terms (friction near stiction, brake and end-stop dampers, tyre slip) are thus
   unconditionally stable; row forces are then evaluated at nu'.
4. The body receives the opposite strut forces at its base joints (Newton-Euler, paper Eqs. 2-3 with
   the gyroscopic term) and is advanced explicitly; it is 35x heavier than a plate, so its modes are
   slow.
5. Positions: semi-implicit (symplectic) Euler, `x' = x + dt v'`; orientations `R' = exp([omega'
  dt]x) R`
   (Rodrigues, exactly orthonormal; re-orthonormalised every 256 substeps against round-off).

Stability: the explicit stiffnesses (brake hold, end-stops, tyre) are checked at load time against
`omega_max dt <= 1.6` (plant/params.py); with dampers and friction set to zero the scheme is
symplectic Euler, whose energy error stays bounded (no drift) - tests/plant/test_rigid_body.py.
Neglected on purpose: the wheel's gyroscopic coupling and the inertia coupling between plate pitch
and wheel spin (the spin axis is taken as world Y; the plates roll and yaw little).
"""

from __future__ import annotations

import numpy as np

from plant import contact as ct
from plant import kernels, tyre
from plant.actuator import ActuatorBank
from plant.geometry import cross, cross_cols, orthonormalize, rotvec_matrix, skew
from plant.params import RobotParams

REORTHO_EVERY = 256


class Mechanism:
    """State and substep of one body carrying n_legs Stewart legs (fixed_base: the rig, body =
    world).

    State, world frame: `P` (n+1, 3) positions and `R` (n+1, 3, 3) orientations, rows 0..n-1 the
    plates (B origin = plate CoM), row n the body (CoM); `nu` (n, 7) plate (v, omega) and wheel spin
    rate; `vb`, `wb` the body's (v, omega); `drive_i` (n,) the wheel drives' speed-loop
    integrators (N m, plant/contact.py `drive_torque`).
    """

    def __init__(
        self,
        params: RobotParams,
        leg_offsets: np.ndarray,
        actuators: ActuatorBank,
        contacts: ct.WheelContacts | None,
        fixed_base: bool,
        compiled: bool = True,
    ) -> None:
        n = leg_offsets.shape[0]
        self.compiled = compiled  # False: every substep runs `step_reference` (numpy)
        geo = params.geometry
        self.p = params
        self.n_legs = n
        self.fixed_base = fixed_base
        self.act = actuators
        self.contacts = contacts
        self.a_body = (
            leg_offsets[:, None, :] + geo.a[None]
        )  # base joints in the body frame (n, 6, 3)
        self.b = geo.b
        self.g_vec = np.array([0.0, 0.0, -params.gravity_mps2])
        self.m_p = params.plate_mass_kg
        self.i_p = params.plate_inertia_kgm2
        self.m_b = params.body.mass_kg
        self.i_b = params.body.inertia_kgm2
        self.i_w = params.wheel.inertia_kgm2
        self.r_w = params.wheel.radius_m
        self.axle_off = params.wheel.axle_offset_m
        self.omega_target = 0.0  # wheel speed setpoint (rad/s) and its ramped value the loop tracks
        self.omega_ref = 0.0
        self.drive_i = np.zeros(n)  # wheel drives' speed-loop integrators (N m), updated in place
        self._dt = params.substep_ns * 1e-9
        self.P = np.zeros((n + 1, 3))
        self.R = np.repeat(np.eye(3)[None], n + 1, axis=0)
        self.nu = np.zeros((n, 7))
        self.vb = np.zeros(3)
        self.wb = np.zeros(3)
        self.theta = np.zeros(n)
        # outputs of the last substep
        self.ab = np.zeros(3)
        self.f_strut = np.zeros((n, 6))
        self.fn = np.zeros(n)
        self.ft = np.zeros(n)
        self.support = np.zeros(n)
        self.wheel_x = np.zeros(n)
        self.tyre_z = np.zeros((n, 2))  # carcass deflection (longitudinal, lateral), m
        self._tyre_in = [(0.0, 0.0, True)] * n  # per wheel: V, F_n, sliding (set by _contact_rows)
        self._steps = 0
        rows = 6 + (3 if contacts is not None else 0)
        self._a_cols = np.ascontiguousarray(self.a_body.reshape(-1, 3).T)  # (3, n*6)
        self._b_cols = np.ascontiguousarray(geo.b.T)  # (3, 6)
        self._weight = self.m_p * self.g_vec
        self._GT = np.zeros((n, 7, rows))  # transposed row Jacobians: column k = row k
        self._bias = np.zeros((n, rows))
        self._f = np.zeros((n, rows))
        self._c = np.zeros((n, rows))
        self._q = np.zeros((n, 7))
        self._mnu = np.zeros((n, 7))
        self._M = np.zeros((n, 7, 7))
        self._M[:, [0, 1, 2], [0, 1, 2]] = self.m_p
        self._M[:, 6, 6] = self.i_w
        if contacts is not None:
            self._GT[:, 6, 6] = -self.r_w  # constant parts of the slip and rolling rows
            self._GT[:, 4, 8] = -self.r_w
            self._GT[:, 6, 8] = self.r_w
        self.kinematics()
        self._init_kernel(rows)

    def _init_kernel(self, rows: int) -> None:
        """Preallocated arrays of the compiled substep (plant/kernels.py)."""
        n = self.n_legs
        self._k = kernels.constants(self.p)
        self._a_body = np.ascontiguousarray(self.a_body)
        self._b_c = np.ascontiguousarray(self.b)
        if self.contacts is not None:
            self._seg, self._count = self.contacts.segments, self.contacts.counts
            self._ceiling = np.asarray(self.contacts.ceilings, dtype=float)
        else:
            self._seg, self._count = np.zeros((n, 1, 4)), np.zeros(n, dtype=np.int64)
            self._ceiling = np.zeros(n)
        self._sides = np.arange(n, dtype=np.int64)  # the contact arrays are per wheel already
        self._body = np.zeros((3, 3))
        self._body_views = tuple(self._body)  # vb, wb, ab as fixed views
        self._omega = np.zeros(2)
        self._lengths_k = np.zeros((n, 6))
        self._rates_k = np.zeros((n, 6))
        self._f_strut_k = np.zeros((n, 6))
        self._wout = np.zeros((kernels.W_COUNT, n))
        w = self._wout
        self._wout_views = (w[kernels.W_FN], w[kernels.W_FT], w[kernels.W_SUPPORT], w[kernels.W_X])
        self._work = np.zeros((n, 2 * rows + 24))

    # views used by the plant wrappers and ground truth
    @property
    def pp(self) -> np.ndarray:
        return self.P[: self.n_legs]

    @property
    def pb(self) -> np.ndarray:
        return self.P[self.n_legs]

    @property
    def Rp(self) -> np.ndarray:
        return self.R[: self.n_legs]

    @property
    def Rb(self) -> np.ndarray:
        return self.R[self.n_legs]

    @property
    def vp(self) -> np.ndarray:
        return self.nu[:, 0:3]

    @property
    def wp(self) -> np.ndarray:
        return self.nu[:, 3:6]

    @property
    def ww(self) -> np.ndarray:
        return self.nu[:, 6]

    # -- kinematics ------------------------------------------------------------------------------
    def kinematics(self) -> None:
        """Strut lengths, unit vectors, Jacobian rows and rates of the current state (cached).

        Column layout: s, rb are (n, 3, 6), axis 1 = x, y, z and axis 2 = strut; the Jacobian is
        kept
        transposed, `GT[:, 0:6, 0:6]` = J_p (paper Eq. 10) of each leg, in world axes.
        """
        n = self.n_legs
        rb_mat = self.R[n]
        ra = rb_mat @ self._a_cols  # (3, n*6) base joints relative to the body CoM, world axes
        rb = self.R[:n] @ self._b_cols  # (n, 3, 6) plate joints relative to the plate CoM
        ra = ra.reshape(3, n, 6).transpose(1, 0, 2)
        lvec = rb - ra + (self.P[:n] - self.P[n])[:, :, None]
        self.lengths = np.sqrt((lvec * lvec).sum(axis=1))
        s = lvec / self.lengths[:, None, :]
        self.s, self.rb = s, rb
        gt = self._GT
        gt[:, 0:3, :6] = s
        gt[:, 3:6, :6] = cross_cols(rb, s)
        rates = (self.nu[:, None, :6] @ gt[:, :6, :6])[:, 0, :]
        if not self.fixed_base:
            v_base = skew(self.wb) @ ra + self.vb[:, None]  # velocity of each base joint
            self._bias[:, :6] = -(s * v_base).sum(axis=1)
            rates += self._bias[:, :6]
        self.rates = rates

    # -- one substep -----------------------------------------------------------------------------
    def step(self, t_ns: int, dt: float) -> None:
        """Advance the state by dt seconds; t_ns is the substep's start (for the drives' command
        queue). The compiled twin of `step_reference` (plant/kernels.py) unless `compiled` is off.
        """
        if not self.compiled:
            self.step_reference(t_ns, dt)
            return
        self._dt = dt
        self.act.update(t_ns, dt, self.lengths)
        body, wout = self._body, self._wout
        om = self._adopt_inputs()
        act = self.act
        kernels.substep(
            dt, self._k, self.fixed_base, self._a_body, self._b_c, self._seg, self._count,
            self._ceiling, self._sides, self.P, self.R, self.nu, body, self.theta, self._GT,
            self._bias, self._lengths_k, self._rates_k, self.tyre_z, om, self.drive_i, act.mode,
            act.hold_m, act.motor_force_n, self._f_strut_k, wout, self._work,
        )
        self._adopt_outputs(1)

    def _adopt_inputs(self) -> np.ndarray:
        """The kernels' input arrays take the state a reference step may have left in fresh arrays
        (no copy when it is ours); returns the wheel speeds' array (target, reference)."""
        body = self._body
        if self.vb is not self._body_views[0]:
            body[0], body[1], body[2] = self.vb, self.wb, self.ab
        if self.lengths is not self._lengths_k:
            self._lengths_k[:] = self.lengths
            self._rates_k[:] = self.rates
        if self.nu.dtype != np.float64 or not self.nu.flags.c_contiguous:
            self.nu = np.ascontiguousarray(self.nu, dtype=float)
        om = self._omega
        om[0], om[1] = self.omega_target, self.omega_ref
        return om

    def advance(
        self, t_ns: int, n_max: int, substep_ns: int, ring: np.ndarray, ring_at: int
    ) -> tuple[int, int]:
        """Up to `n_max` substeps of `substep_ns` from t_ns in one compiled call (`step`'s, in a
        loop), stopping before the next drive event or re-orthonormalisation; each substep's
        lengths go into `ring` from row `ring_at` (the strut sensors' history).

        Returns (substeps done >= 1, the next ring row). The same arithmetic as `step` per substep,
        so the same state bit for bit."""
        dt = substep_ns * 1e-9
        act = self.act
        act.apply_due(t_ns, dt, self.lengths)
        quiet = -(-(act.next_event_ns() - t_ns) // substep_ns)  # substeps before the next event
        n = max(1, min(n_max, quiet, REORTHO_EVERY - self._steps % REORTHO_EVERY))
        self._dt = dt
        body = self._body
        om = self._adopt_inputs()
        ring_at = kernels.substeps(
            n, act.alpha, act.target_n, ring, ring_at, dt, self._k, self.fixed_base,
            self._a_body, self._b_c, self._seg, self._count, self._ceiling, self._sides, self.P,
            self.R, self.nu, body, self.theta, self._GT, self._bias, self._lengths_k,
            self._rates_k, self.tyre_z, om, self.drive_i, act.mode, act.hold_m,
            act.motor_force_n, self._f_strut_k, self._wout, self._work,
        )
        self._adopt_outputs(n)
        return n, ring_at

    def _adopt_outputs(self, n: int) -> None:
        """After n compiled substeps: the state views, the step count, the re-orthonormalisation."""
        self.omega_ref = float(self._omega[1])
        self.vb, self.wb, self.ab = self._body_views
        self.lengths, self.rates, self.f_strut = self._lengths_k, self._rates_k, self._f_strut_k
        if self.contacts is not None:
            self.fn, self.ft, self.support, self.wheel_x = self._wout_views
        self._steps += n
        if self._steps % REORTHO_EVERY == 0:
            self.R[:] = orthonormalize(self.R)
            kernels.kinematics(
                self.fixed_base, self._a_body, self._b_c, self.P, self.R, self.nu, self._body,
                self._GT, self._bias, self._lengths_k, self._rates_k,
            )

    def step_reference(self, t_ns: int, dt: float) -> None:
        """`step` in numpy: the reference the compiled kernel is tested against."""
        n = self.n_legs
        self._dt = dt
        self.act.update(t_ns, dt, self.lengths)
        f_ax, c_ax = self.act.axial(self.lengths, self.rates)
        gt, bias, frow, crow, M, q = self._GT, self._bias, self._f, self._c, self._M, self._q
        frow[:, :6] = f_ax
        crow[:, :6] = c_ax

        rp = self.R[:n]
        i_world = (rp * self.i_p) @ rp.transpose(0, 2, 1)
        M[:, 3:6, 3:6] = i_world
        nu = self.nu
        mnu = self._mnu
        mnu[:, 0:3] = self.m_p * nu[:, 0:3]
        mnu[:, 3:6] = (i_world @ nu[:, 3:6, None])[..., 0]
        mnu[:, 6] = self.i_w * nu[:, 6]
        q[:, 0:3] = self._weight
        q[:, 3:6] = -cross(nu[:, 3:6], mnu[:, 3:6])  # gyroscopic term of Euler's equation
        q[:, 6] = 0.0
        if self.contacts is not None:
            self._contact_rows(q)

        g = gt.transpose(0, 2, 1)
        a_mat = M + dt * ((gt * crow[:, None, :]) @ g)
        rhs = mnu + dt * (q + (gt @ (frow - crow * bias)[..., None])[..., 0])
        nu_new = np.linalg.solve(a_mat, rhs[..., None])
        u_row = (g @ nu_new)[..., 0] + bias
        row_force = frow - crow * u_row
        nu_new = nu_new[..., 0]
        self.f_strut = f = row_force[:, :6]
        if self.contacts is not None:
            self.ft = row_force[:, 6]
            self.support = self.fn * self._nz + self.ft * self._tz
            self._tyre_update(u_row, row_force, dt)

        P, R = self.P, self.R
        if self.fixed_base:
            self.nu = nu_new
            P[:n] += dt * nu_new[:, 0:3]
            R[:n] = rotvec_matrix(nu_new[:, 3:6] * dt) @ R[:n]
        else:
            self._body_step(dt, (gt[:, :6, :6] @ f[..., None])[..., 0])
            self.nu = nu_new
            P[:n] += dt * nu_new[:, 0:3]
            P[n] += dt * self.vb
            R[:] = rotvec_matrix(np.vstack([nu_new[:, 3:6], self.wb]) * dt) @ R
        self.theta += dt * nu_new[:, 6]
        self._steps += 1
        if self._steps % REORTHO_EVERY == 0:
            self.R[:] = orthonormalize(self.R)
        self.kinematics()

    def _body_step(self, dt: float, wrench: np.ndarray) -> None:
        """Newton-Euler for the body (paper Eqs. 2-3, Euler's equation in the body frame).

        `wrench` (n, 6): the struts' force and moment on each plate about its B; the body gets the
        opposite, moved to its CoM. Plain floats: for a handful of 3-vectors they beat numpy calls.
        """
        n = self.n_legs
        px0, py0, pz0 = self.P[n].tolist()
        fx = fy = fz = tx = ty = tz = 0.0
        for (wx, wy, wz, mx, my, mz), (px, py, pz) in zip(
            wrench.tolist(), self.P[:n].tolist(), strict=True
        ):
            dx, dy, dz = px - px0, py - py0, pz - pz0
            fx -= wx
            fy -= wy
            fz -= wz
            tx -= dy * wz - dz * wy + mx
            ty -= dz * wx - dx * wz + my
            tz -= dx * wy - dy * wx + mz
        m = self.m_b
        gx, gy, gz = self.g_vec.tolist()
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self.R[n].tolist()
        wx, wy, wz = self.wb.tolist()
        # body-frame rate and torque: R^T w, R^T tau
        bx = r00 * wx + r10 * wy + r20 * wz
        by = r01 * wx + r11 * wy + r21 * wz
        bz = r02 * wx + r12 * wy + r22 * wz
        qx = r00 * tx + r10 * ty + r20 * tz
        qy = r01 * tx + r11 * ty + r21 * tz
        qz = r02 * tx + r12 * ty + r22 * tz
        ix, iy, iz = self.i_b.tolist()
        # Euler: I dw/dt = tau - w x (I w)
        ax = (qx - (iz - iy) * by * bz) / ix
        ay = (qy - (ix - iz) * bz * bx) / iy
        az = (qz - (iy - ix) * bx * by) / iz
        self.ab = np.array([fx / m + gx, fy / m + gy, fz / m + gz])
        self.vb = self.vb + dt * self.ab
        self.wb = np.array(
            [
                wx + dt * (r00 * ax + r01 * ay + r02 * az),
                wy + dt * (r10 * ax + r11 * ay + r12 * az),
                wz + dt * (r20 * ax + r21 * ay + r22 * az),
            ]
        )

    def _tyre_update(self, u_row: np.ndarray, row_force: np.ndarray, dt: float) -> None:
        """Carcass deflections after the substep, from the new slip velocities (plant/tyre.py)."""
        cp, z = self.p.contact, self.tyre_z
        for i, (v_t, fn, sliding) in enumerate(self._tyre_in):
            z[i] = tyre.update(
                z[i, 0], z[i, 1], u_row[i, 6], u_row[i, 7], row_force[i, 6], row_force[i, 7],
                sliding, v_t, fn, dt, cp,
            )

    def _contact_rows(self, q: np.ndarray) -> None:
        """Tyre normal force (explicit) into q; slip and rolling dampers into rows 6..8.

        Per wheel, in plain floats (four wheels: cheaper than a dozen numpy calls). Directions in
        the rolling plane: ground normal n = (nx, 0, nz), tangent t = (nz, 0, -nx), lateral Y.
        """
        cp, wh = self.p.contact, self.p.wheel
        r, n = self.r_w, self.n_legs
        pp = self.P[:n].tolist()
        zaxis = self.R[:n, :, 2].tolist()
        off = self.axle_off
        axle = [
            [p[0] - off * z[0], p[1] - off * z[1], p[2] - off * z[2]]
            for p, z in zip(pp, zaxis, strict=True)
        ]
        depth, normal = self.contacts.query_lists([a[0] for a in axle], [a[2] for a in axle])
        ramp = wh.speed_ramp_mps2 / r * self._dt
        self.omega_ref += min(max(self.omega_target - self.omega_ref, -ramp), ramp)
        w_ref = self.omega_ref
        q_add, g6, g7, coef, expl, fns, xs, nzs, tzs = [], [], [], [], [], [], [], [], []
        tyre_z = self.tyre_z.tolist()
        for i, nu in enumerate(self.nu.tolist()):
            vx, vy, vz, wx, wy, wz, ww = nu
            d, (nx, nz) = depth[i], normal[i]
            ax, ay, az = axle[i]
            px, py, pz = pp[i]
            # contact point on the ground surface, lever arm from the plate CoM
            cx, cy, cz = ax - (r - d) * nx, ay, az - (r - d) * nz
            rx, ry, rz = cx - px, cy - py, cz - pz
            rn = (ry * nz, rz * nx - rx * nz, -ry * nx)  # rc x n
            rt = (-ry * nx, rz * nz + rx * nx, -ry * nz)  # rc x t
            ry_ = (-rz, 0.0, rx)  # rc x Y
            v_n = nx * vx + nz * vz + rn[0] * wx + rn[1] * wy + rn[2] * wz
            v_t = nz * vx - nx * vz + rt[0] * wx + rt[1] * wy + rt[2] * wz
            v_y = vy + ry_[0] * wx + ry_[2] * wz
            fn = ct.normal_force(d, -v_n, cp)
            spin = ww - wy  # wheel rate relative to the plate (what the motor sees)
            zx, zy = tyre_z[i]
            f_x, f_y, c_x, c_y, sliding = tyre.rows(
                zx, zy, v_t - r * spin, v_y, v_t, fn, self._dt, cp
            )
            self._tyre_in[i] = (v_t, fn, sliding)
            c_roll = ct.rolling_coefficient(fn, r * spin, cp)
            tau, self.drive_i[i] = ct.drive_torque(w_ref, spin, self.drive_i[i], self._dt, wh)
            # normal force on the plate, motor reaction about the axle (Y), torque on the wheel
            q_add.append((fn * nx, 0.0, fn * nz, fn * rn[0], fn * rn[1] - tau, fn * rn[2], tau))
            g6.append((nz, 0.0, -nx, rt[0], rt[1] + r, rt[2]))
            g7.append((0.0, 1.0, 0.0, ry_[0], 0.0, ry_[2]))
            coef.append((c_x, c_y, c_roll))
            expl.append((f_x, f_y))
            fns.append(fn)
            xs.append(cx)
            nzs.append(nz)
            tzs.append(-nx)
        q += np.array(q_add)
        gt = self._GT
        gt[:, 0:6, 6] = g6
        gt[:, 0:6, 7] = g7
        self._c[:, 6:9] = coef
        self._f[:, 6:8] = expl
        self.fn = np.array(fns)
        self.wheel_x = np.array(xs)
        self._nz, self._tz = np.array(nzs), np.array(tzs)
