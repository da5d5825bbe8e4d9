"""The limit-turn oscillation in an independent model: CommonRoad's single-track drift model.

CommonRoad's vehicle_dynamics_std (commonroad-vehicle-models 3.0.2, Pacejka Magic Formula tyres) with its BMW
320i (parameters_vehicle2), the friction scaled to mu = 0.5, the steer ramped to a constant value at or past the
lateral limit and held for 20 s, the speed held at 22.2 m/s by a PI controller ("pi") or not at all ("zero").
One JSON line per run: the yaw rate from 6 s on, its oscillation (FFT, zero crossings, peaks, log-decrement
damping ratio), the slip angles, and the eigenvalues of the closed loop linearised at the final state.

    pip install commonroad-vehicle-models scipy     # not one of evesc's dependencies
    python docs/limit_turn_commonroad.py pi,zero 0.02,0.025,0.035,0.05,0.06,0.08,0.1
    python docs/limit_turn_commonroad.py pi 0.04,0.05,0.06,0.094,0.13 --evesc-car   # evesc's car data

docs/limit_turn_oscillation.md has the results.
"""
import json
import math
import sys

import numpy as np
from scipy.integrate import solve_ivp
from scipy.signal import find_peaks
from vehiclemodels.init_std import init_std
from vehiclemodels.parameters_vehicle2 import parameters_vehicle2
from vehiclemodels.vehicle_dynamics_std import vehicle_dynamics_std

VREF = 22.2
MU = 0.5
KP, KI = 0.5, 0.12
T_RAMP0, T_RAMP1, T_END = 0.5, 2.0, 22.0

def make_params(mu=MU):
    p = parameters_vehicle2()
    s = mu / p.tire.p_dy1
    p.tire.p_dy1 = p.tire.p_dy1 * s          # lateral peak friction -> mu
    p.tire.p_dx1 = p.tire.p_dx1 * s          # longitudinal scaled by same factor
    return p

def delta_ref(t, d):
    if t <= T_RAMP0:
        return 0.0
    if t >= T_RAMP1:
        return d
    return d * (t - T_RAMP0) / (T_RAMP1 - T_RAMP0)

def accel_cmd(z, t, mode):
    if mode == 'pi':
        return KP * (VREF - z[3]) + KI * z[9]
    return 0.0

def rhs(t, z, p, d, mode, hold_delta=None):
    x = list(z[:9])
    if hold_delta is None:
        u0 = 20.0 * (delta_ref(t, d) - x[2])   # steering-rate input tracking the reference
    else:
        u0 = 0.0
    a = accel_cmd(z, t, mode)
    f = vehicle_dynamics_std(x, [u0, a], p)
    return list(f) + [VREF - z[3]]

def slips(z, p):
    v, r, beta, dl = z[3], z[5], z[6], z[2]
    af = math.atan((v*math.sin(beta) + r*p.a) / (v*math.cos(beta))) - dl
    ar = math.atan((v*math.sin(beta) - r*p.b) / (v*math.cos(beta)))
    return af, ar

def simulate(d, mode, p):
    x0 = init_std([0, 0, 0, VREF, 0, 0, 0], p) + [0.0]
    # integrator preloaded to zero
    sol = solve_ivp(rhs, (0, T_END), x0, args=(p, d, mode), method='LSODA',
                    max_step=0.005, rtol=1e-8, atol=1e-9, dense_output=False,
                    t_eval=np.arange(0, T_END + 1e-9, 0.005))
    return sol

def analyse(sol, p, mode, d):
    t = sol.t
    Z = sol.y
    m = t >= 6.0
    r = Z[5, m]
    tt = t[m]
    v = Z[3, m]
    af, ar = np.array([slips(Z[:, i], p) for i in np.where(m)[0]]).T
    # lateral accel approx v*(r + beta_dot); use finite diff of beta
    beta = Z[6]
    bdot = np.gradient(beta, t)
    ay = (Z[3] * (Z[5] + bdot))[m]
    rm = r.mean()
    dr = r - rm
    # FFT
    n = len(dr)
    dt = tt[1] - tt[0]
    w = np.hanning(n)
    F = np.abs(np.fft.rfft(dr * w))
    fr = np.fft.rfftfreq(n, dt)
    fdom = fr[1:][np.argmax(F[1:])]
    # zero crossings
    zc = np.where(np.diff(np.sign(dr)) != 0)[0]
    fzc = (len(zc) - 1) / 2 / (tt[zc[-1]] - tt[zc[0]]) if len(zc) > 2 else float('nan')
    # log decrement on yaw rate from ramp end (2 s) on, about the final mean
    m2 = t >= T_RAMP1
    r2 = Z[5, m2] - Z[5, t >= T_END - 3].mean()
    t2 = t[m2]
    pk, _ = find_peaks(r2)
    pk = [i for i in pk if r2[i] > 1e-6]
    zeta = float('nan')
    fpk = float('nan')
    if len(pk) >= 3:
        A = r2[pk]
        dl = np.log(A[:-1] / A[1:])
        dlm = np.median(dl[:4])
        zeta = dlm / math.sqrt(4 * math.pi**2 + dlm**2)
        fpk = 1.0 / np.median(np.diff(t2[pk])[:4])
    return dict(delta=d, mode=mode, r_mean=rm, r_min=r.min(), r_max=r.max(),
                r_pp=r.max() - r.min(), f_fft=fdom, f_zc=fzc, f_peaks=fpk,
                zeta_logdec=zeta, npeaks=len(pk),
                v_mean=v.mean(), v_min=v.min(), ay_mean=ay.mean(),
                af_min=af.min(), af_max=af.max(), ar_min=ar.min(), ar_max=ar.max(),
                beta_end=Z[6, -1], spun=bool(abs(Z[6]).max() > 0.5))

def linearise(sol, p, d, mode):
    """Jacobian of the closed-loop rhs (steer frozen) at the final state;
    dynamic states v, r, beta, wf, wr, integrator (x,y,psi do not feed back)."""
    z0 = sol.y[:, -1].copy()
    idx = [3, 5, 6, 7, 8] + ([9] if mode == 'pi' else [])
    f0 = np.array(rhs(0, z0, p, d, mode, hold_delta=True))
    J = np.zeros((len(idx), len(idx)))
    for j, k in enumerate(idx):
        h = 1e-6 * max(1.0, abs(z0[k]))
        zp = z0.copy()
        zp[k] += h
        zm = z0.copy()
        zm[k] -= h
        fp = np.array(rhs(0, zp, p, d, mode, hold_delta=True))
        fm = np.array(rhs(0, zm, p, d, mode, hold_delta=True))
        J[:, j] = ((fp - fm) / (2 * h))[idx]
    ev = np.linalg.eigvals(J)
    out = []
    for e in sorted(ev, key=lambda e: -e.real):
        if e.imag > 1e-9:
            wn = abs(e)
            out.append(('osc', wn / 2 / math.pi, -e.real / wn, e))
        elif abs(e.imag) <= 1e-9:
            out.append(('real', e.real))
    return f0[[3, 5, 6]], out

def use_evesc_car(p):
    """evesc's car in CommonRoad's model, keeping its tyre shape: m 1480 kg, I_z 1808 kg m^2, l_f 1.22 m,
    l_r 1.44 m, h 0.49 m, and 160 kN/rad of linear cornering stiffness per axle (2 x 80000, the front axle told
    by its larger static load)."""
    global vehicle_dynamics_std
    import types

    import vehiclemodels.utils.tire_model as tm
    import vehiclemodels.vehicle_dynamics_std as vds
    p.m, p.I_z, p.a, p.b, p.h_s = 1480.0, 1808.0, 1.22, 1.44, 0.49
    g, length = 9.81, p.a + p.b
    fz_front, fz_rear = p.m * g * p.b / length, p.m * g * p.a / length
    threshold = 0.5 * (fz_front + fz_rear)

    def lateral(alpha, gamma, fz, tire):
        tire.p_ky1 = -160000.0 / (fz_front if fz > threshold else fz_rear)
        return tm.formula_lateral(alpha, gamma, fz, tire)
    shim = types.SimpleNamespace(**{k: getattr(tm, k) for k in dir(tm) if not k.startswith('_')})
    shim.formula_lateral = lateral
    vds.tire_model = shim
    vehicle_dynamics_std = vds.vehicle_dynamics_std
    return p


if __name__ == '__main__':
    p = make_params()
    if '--evesc-car' in sys.argv:
        sys.argv.remove('--evesc-car')
        p = use_evesc_car(p)
    deltas = [float(s) for s in sys.argv[2].split(',')]
    modes = sys.argv[1].split(',')
    res = []
    for mode in modes:
        for d in deltas:
            sol = simulate(d, mode, p)
            a = analyse(sol, p, mode, d)
            fres, eig = linearise(sol, p, d, mode)
            a['resid_end'] = [float(x) for x in fres]
            a['eig'] = [(e[0], round(e[1], 4), round(e[2], 4)) if e[0] == 'osc' else (e[0], round(float(e[1]), 4))
                        for e in eig]
            res.append(a)
            print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in a.items()}), flush=True)
