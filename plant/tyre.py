"""Tyre tangential force: carcass spring and damper in series with the friction limit.

Model: a lumped bristle (elasto-plastic, "single contact point" transient tyre, Pacejka, *Tyre and
Vehicle Dynamics*, 3rd ed., Sec. 7.2, with the friction limit of the brush model, Sec. 3.2). Per
wheel and direction j in {longitudinal, lateral} the contact patch is connected to the rim by the
carcass: deflection z_j (m), force

    F_j = k_j z_j + c_j dz_j/dt,      |F| = |(F_x, F_y)| <= mu F_n,

and while the patch sticks to the ground the deflection follows the rim's slip velocity u_j (m/s,
the contact point's velocity over the ground, `u_x` = v_t - r omega, `u_y` = lateral) and relaxes
with the distance rolled over the relaxation length sigma_j (m):

    dz_j/dt = -u_j - (|V| / sigma_j) z_j,      V = forward speed of the contact point.

Standing (V = 0) this is a spring of stiffness k_j; rolling at slip angle alpha the force settles
at -k_y sigma_y tan(alpha) (cornering stiffness C_Falpha = k_y sigma_y) after about sigma_y of
travel. When the force the carcass would carry exceeds mu F_n the patch slides: the force is mu F_n
along the carcass force's direction and the deflection stays at the limit (k z = F).

Why this and not slip-with-relaxation-length: the deflection form has a true spring at standstill
(the robot stands and steers slowly; slip angles are undefined at V = 0), and needs no
regularisation of the friction (no division by a slip speed anywhere).

Integration (within the plant's linearly implicit step, plant/rigid_body.py): with
`a_j = 1 / (1 + dt |V| / sigma_j)` the sticking update `z' = a (z - dt u')` makes the force
affine in the new slip velocity, `F = f - c u'` with `f = a k z + c_d (a - 1) z / dt` and
`c = a (k dt + c_d)`: a row of the implicit solve. Stick or slide is decided before the solve
from the trial force at the old slip velocity; a sliding wheel's force is explicit. Stick -> slide
and back are continuous in force (the trial force equals the limit at the switch), so the switch
does not chatter.
"""

from __future__ import annotations

import math

from plant.params import ContactParams


def rows(
    zx: float, zy: float, ux: float, uy: float, v_roll: float, fn: float, dt: float,
    p: ContactParams,
) -> tuple[float, float, float, float, bool]:
    """Implicit rows `F_j = f_j - c_j u_j'` of the carcass force (N, N s/m) and whether it slides.

    `zx, zy`: carcass deflections (m); `ux, uy`: slip velocities at the start of the substep (m/s);
    `v_roll`: forward speed of the contact point (m/s); `fn`: normal force (N); `dt` (s).
    Returns (f_x, f_y, c_x, c_y, sliding); a sliding tyre has c = 0 and |f| = mu F_n.
    """
    ax = 1.0 / (1.0 + dt * abs(v_roll) / p.longitudinal_relaxation_m)
    ay = 1.0 / (1.0 + dt * abs(v_roll) / p.lateral_relaxation_m)
    fx = ax * p.longitudinal_stiffness * zx + p.longitudinal_damping * (ax - 1.0) * zx / dt
    fy = ay * p.lateral_stiffness * zy + p.lateral_damping * (ay - 1.0) * zy / dt
    cx = ax * (p.longitudinal_stiffness * dt + p.longitudinal_damping)
    cy = ay * (p.lateral_stiffness * dt + p.lateral_damping)
    tx, ty = fx - cx * ux, fy - cy * uy  # trial force: sticking, at the old slip velocity
    limit = p.friction_coeff * fn
    if limit <= 0.0:  # unloaded: no tangential force at all
        return 0.0, 0.0, 0.0, 0.0, True
    mag = math.sqrt(tx * tx + ty * ty)
    if mag <= limit:
        return fx, fy, cx, cy, False
    return limit * tx / mag, limit * ty / mag, 0.0, 0.0, True


def update(
    zx: float, zy: float, ux: float, uy: float, force_x: float, force_y: float, sliding: bool,
    v_roll: float, fn: float, dt: float, p: ContactParams,
) -> tuple[float, float]:
    """Carcass deflections (m) after the substep from the new slip velocities `ux, uy` (m/s).

    Sticking: `z' = a (z - dt u')`; sliding: the deflection that carries the sliding force
    (`force_x, force_y`, N). Either way |k z'| is kept within mu F_n (elasto-plastic bristle).
    """
    kx, ky = p.longitudinal_stiffness, p.lateral_stiffness
    if sliding:
        zx, zy = force_x / kx, force_y / ky
    else:
        zx = (zx - dt * ux) / (1.0 + dt * abs(v_roll) / p.longitudinal_relaxation_m)
        zy = (zy - dt * uy) / (1.0 + dt * abs(v_roll) / p.lateral_relaxation_m)
    limit = p.friction_coeff * fn
    mag = math.hypot(kx * zx, ky * zy)
    if mag > limit:
        s = limit / mag
        zx, zy = zx * s, zy * s
    return zx, zy
