"""Derive the robot's equations of motion with sympy and check them against the code.

    python docs/robot_derivation.py        # needs sympy (not a tiltfusion dependency); ~1 min

What docs/robot.md writes down by hand, done by machine: the Lagrangian in the full
coordinates q = (x, y, psi, theta, phi_L, phi_R), the rolling constraints as q' = S(q) nu
with independent speeds nu = (phi_L', phi_R', theta'), and Lagrange's equations with
multipliers reduced by S^T (the multipliers, the floor's forces, drop out):

    S^T ( d/dt dL/dq' - dL/dq ) = S^T Q.

It prints the three reduced equations in (phi, theta, psi) and then compares the
accelerations they give with ``RobotModel.derivative`` (motors and friction off, which
leaves the conservative and the rolling-constraint terms) at random states.
"""

from __future__ import annotations

import random

import sympy as sp

from tiltfusion.sim.robot import RobotModel, RobotParams

t = sp.symbols("t")
m_b, m_w, l, r, W, I_xx, I_yy, I_zz, I_wa, I_wd, n, J_m, g = sp.symbols(
    "m_b m_w l r W I_xx I_yy I_zz I_wa I_wd n J_m g", positive=True)
x, y, psi, th, pL, pR = (sp.Function(s)(t) for s in ("x", "y", "psi", "theta", "phi_L", "phi_R"))
q = [x, y, psi, th, pL, pR]
qd = [sp.diff(v, t) for v in q]

# axle speed along and across the heading
u = qd[0] * sp.cos(psi) + qd[1] * sp.sin(psi)
w = -qd[0] * sp.sin(psi) + qd[1] * sp.cos(psi)
dpsi, dth = qd[2], qd[3]
c, s = sp.cos(th), sp.sin(th)
half = sp.Rational(1, 2)
T_body = (half * m_b * ((u + l * c * dth) ** 2 + (w + l * s * dpsi) ** 2 + (l * s * dth) ** 2)
          + half * (I_xx * s ** 2 * dpsi ** 2 + I_yy * dth ** 2 + I_zz * c ** 2 * dpsi ** 2))
T_wheels = m_w * (u ** 2 + W ** 2 * dpsi ** 2 / 4 + w ** 2) + half * I_wa * (qd[4] ** 2 + qd[5] ** 2) + I_wd * dpsi ** 2
T_rotors = half * n ** 2 * J_m * ((qd[4] - dth) ** 2 + (qd[5] - dth) ** 2)
L = T_body + T_wheels + T_rotors - m_b * g * l * c
E = [sp.diff(sp.diff(L, qd[i]), t) - sp.diff(L, q[i]) for i in range(6)]

# rolling without slip: q' = S nu, nu = (phi_L', phi_R', theta')
wL, wR, wth, aL, aR, ath = sp.symbols("wL wR wth aL aR ath")
S = sp.Matrix([[sp.cos(psi) * r / 2, sp.cos(psi) * r / 2, 0], [sp.sin(psi) * r / 2, sp.sin(psi) * r / 2, 0],
               [-r / W, r / W, 0], [0, 0, 1], [1, 0, 0], [0, 1, 0]])
nu, nud = sp.Matrix([wL, wR, wth]), sp.Matrix([aL, aR, ath])
qdot = S * nu
qddot = S * nud + S.diff(psi) * (r / W * (wR - wL)) * nu
subs = {sp.diff(q[i], t, 2): qddot[i] for i in range(6)}
subs.update({qd[i]: qdot[i] for i in range(6)})
reduced = sp.simplify(S.T * sp.Matrix([e.subs(subs) for e in E]))

# to (phi, theta, psi): phi = (phi_L + phi_R)/2, psi = r (phi_R - phi_L)/W
dphi, dps, ddphi, ddps = sp.symbols("dphi dpsi ddphi ddpsi")
to_mean = {wL: dphi - W / (2 * r) * dps, wR: dphi + W / (2 * r) * dps,
           aL: ddphi - W / (2 * r) * ddps, aR: ddphi + W / (2 * r) * ddps}
rl, rr, rth = (sp.expand(e.subs(to_mean)) for e in reduced)
theta = sp.Symbol("theta")
eqs = {"phi": rl + rr, "theta": rth, "psi": W / (2 * r) * (rr - rl)}
eqs = {k: sp.expand(sp.simplify(v.subs(th, theta))) for k, v in eqs.items()}
for k, v in eqs.items():
    print(f"{k}: {sp.collect(v, [ddphi, ath, ddps])} = Q_{k}\n")

# ------------------------------------------------------------------ check the code
p = RobotParams()
num = {m_b: p.body_mass_kg, m_w: p.wheel_mass_kg, l: p.body_com_height_m, r: p.wheel_radius_m,
       W: p.track_width_m, I_xx: p.body_roll_inertia_kgm2, I_yy: p.body_pitch_inertia_kgm2,
       I_zz: p.body_yaw_inertia_kgm2, I_wa: p.wheel_axle_inertia_kgm2, I_wd: p.wheel_diameter_inertia_kgm2,
       n: p.gear_ratio, J_m: p.motor_rotor_inertia_kgm2, g: p.gravity_mps2}
model = RobotModel(p, motors=False, friction=False)
rng = random.Random(1)
worst = 0.0
for _ in range(20):
    st = (0.0, rng.uniform(-1.2, 1.2), 0.0, rng.uniform(-20, 20), rng.uniform(-5, 5), rng.uniform(-5, 5), 0.0, 0.0)
    _, th_v, _, dphi_v, dth_v, dpsi_v, _, _ = st
    vals = {**num, theta: th_v, dphi: dphi_v, wth: dth_v, dps: dpsi_v}
    sol = sp.solve([eqs[k].subs(vals) for k in ("phi", "theta", "psi")], [ddphi, ath, ddps], dict=True)[0]
    ref = [float(sol[ddphi]), float(sol[ath]), float(sol[ddps])]
    got = model.derivative(st, 0.0, 0.0)[3:6]
    worst = max(worst, max(abs(a - b) / (1.0 + abs(a)) for a, b in zip(ref, got)))
print(f"largest relative difference between sympy and RobotModel.derivative at 20 random states: {worst:.1e}")
assert worst < 1e-9
