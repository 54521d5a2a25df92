"""The one stepping kernel of the project (compiled with numba).

``advance`` moves P independent operating points n steps of dt. The sim node (P = 1), the
stability sweep (P = grid) and the diagnosis all call it; nothing else in the project steps the
model. Layouts of the packed arrays are the ``LAW_*``, ``S_*``, ``ST_*`` and ``CH_*`` indices.

Schemes
-------
SCHEME_PAPER (Sec. 4, exactly): with T_i = T(w_i, a_i) and a_i from the previous step,
    1. v_{i+1} = v_i + dt (-phi_b T_i - D v_i - K q_i - r Omega')
    2. q_{i+1} = q_i + dt v_i
    3. a_{i+1} = phi_b . (v_{i+1} - v_i) / dt + Omega'
SCHEME_IMPLICIT_BIT (default): symplectic Euler for the elastic part, implicit damping, and the
bit torque taken at the end of the step, T = T(w_{i+1}, (w_{i+1} - w_i)/dt). Because T enters only
through phi_b, the step reduces to one scalar equation for the new bit speed w,
    F(w) = w + c T(w, (w - w_i)/dt) - w* = 0,   c = dt sum_j phi_bj^2 / (1 + dt d_j),
where w* is the bit speed the step would give without bit torque. F is continuous and strictly
increasing (tanh and H increase with w and with a; the weakening slope is ~1e-3 of 1/c), so the
root is unique and bracketed by w* -/+ c T_max. It is found by safeguarded Newton. This removes
the explicit scheme's stick-phase chatter (bit stiffness b0 b1 ~ 3e7 N m s/rad) and resolves the
acceleration <-> H algebraic loop of Eq. 13 consistently within the step.
"""

from __future__ import annotations

import math
import types

import numba
import numpy as np

# Packed law parameters (laws.BitRockLaw.packed)
LAW_B0, LAW_B1, LAW_B2, LAW_B3, LAW_B4, LAW_B5 = 0, 1, 2, 3, 4, 5
LAW_BETA1, LAW_BETA2, LAW_WOB_REF, LAW_SPEED_SCALE, LAW_ACCEL_SCALE, LAW_TMAX_PER_N = range(6, 12)
LAW_SIZE = 12

# Per-point scalar state, array of shape (P, S_SIZE)
S_TIME, S_THETA_TOP, S_OMEGA_TOP, S_OMEGA_TOP_DOT, S_OMEGA_SET, S_WOB = range(6)
S_BIT_SPEED, S_BIT_ACCEL, S_BIT_TORQUE = 6, 7, 8
S_BIT_DTDW, S_BIT_DTDA = 9, 10  # partials of the law at the last solve (Newton's first guess)
S_ROCK_FACTOR = 11  # multiplies b0 (rock strength / formation change); the law sees WOB * factor
S_SIZE = 12

# Per-point running statistics since the last reset, shape (P, ST_SIZE)
ST_MIN_BIT_SPEED, ST_MAX_BIT_SPEED, ST_STEPS, ST_SUM_BIT_TORQUE, ST_SUM_BIT_SPEED = range(5)
ST_SOLVER_ITERATIONS = 5  # implicit scheme: total Newton iterations (solver effort)
ST_SIZE = 6

# Recorded channels, array of shape (n_records, P, CH_SIZE)
CH_TIME, CH_TOP_SPEED, CH_BIT_ANGLE, CH_BIT_SPEED, CH_BIT_ACCEL, CH_BIT_TORQUE = range(6)
CH_SURFACE_TORQUE = 6
CH_SIZE = 7

# ROM constants, array of shape (ROM_SIZE,)
ROM_K_TOP, ROM_STATIC_T, ROM_STATIC_W, ROM_SIZE = 0, 1, 2, 3

SCHEME_PAPER = 0
SCHEME_IMPLICIT_BIT = 1

STATUS_OK = 0
STATUS_NONFINITE = 1   # NaN/inf appeared in the state
STATUS_RUNAWAY = 2     # |bit speed| exceeded SPEED_LIMIT_RAD_S: numerical blow-up
STATUS_NO_ROOT = 3     # implicit bit equation did not converge (should not happen)
SPEED_LIMIT_RAD_S = 1.0e4

_NEWTON_MAX_IT = 80

_jit = numba.njit(cache=True, fastmath=False, nogil=True)
_TANH_ONE = 19.5  # |z| > 19.5: tanh(z) == +-1.0 exactly in double precision


@numba.njit(cache=True, nogil=True, inline="always")
def _tanh(z):
    if z > _TANH_ONE:
        return 1.0
    if z < -_TANH_ONE:
        return -1.0
    return math.tanh(z)


@_jit
def law_torque(p, w, a, wob):
    """Torque on bit [N m] for speed w [rad/s], acceleration a [rad/s^2], WOB [N]. Eq. 12, 13."""
    x = p[LAW_SPEED_SCALE] * w
    y = abs(x)
    s = 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)
    frac = 0.0
    if y > 0.0 and p[LAW_B2] != 0.0:
        ly = math.log(y)
        frac = p[LAW_B2] * math.exp(p[LAW_B4] * ly) / (1.0 + p[LAW_B3] * math.exp(p[LAW_B5] * ly))
    h = p[LAW_BETA1] * _tanh(p[LAW_BETA2] * p[LAW_ACCEL_SCALE] * a) * s  # Eq. 13
    return wob / p[LAW_WOB_REF] * p[LAW_B0] * (_tanh(p[LAW_B1] * x) + s * frac * (1.0 + h))


@_jit
def law_torque_array(p, w, a, wob, out):
    for i in range(w.shape[0]):
        out[i] = law_torque(p, w[i], a[i], wob[i])


@_jit
def _law_with_slope(p, w, a, wob):
    """(T, dT/dw, dT/da): torque and its partial derivatives at (w, a)."""
    x = p[LAW_SPEED_SCALE] * w
    y = abs(x)
    s = 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)
    frac = 0.0
    dfrac = 0.0
    if y > 0.0 and p[LAW_B2] != 0.0:
        ly = math.log(y)
        yb4 = math.exp(p[LAW_B4] * ly)
        b3yb5 = p[LAW_B3] * math.exp(p[LAW_B5] * ly)
        den = 1.0 + b3yb5
        frac = p[LAW_B2] * yb4 / den
        dfrac = frac * (p[LAW_B4] / y - p[LAW_B5] * b3yb5 / (y * den))  # d frac / dy
    k = wob / p[LAW_WOB_REF] * p[LAW_B0]
    th = _tanh(p[LAW_B1] * x)
    ka = p[LAW_BETA2] * p[LAW_ACCEL_SCALE]
    ta = _tanh(ka * a) if p[LAW_BETA1] != 0.0 else 0.0
    h = p[LAW_BETA1] * ta * s
    torque = k * (th + s * frac * (1.0 + h))
    dtorque_dw = k * p[LAW_SPEED_SCALE] * (p[LAW_B1] * (1.0 - th * th) + dfrac * (1.0 + h))
    dtorque_da = k * frac * p[LAW_BETA1] * ka * (1.0 - ta * ta)
    return torque, dtorque_dw, dtorque_da


@_jit
def solve_bit_speed(p, w_star, c, w_prev, wob, dt, w_guess):
    """Root of F(w) = w + c T(w, (w - w_prev)/dt) - w_star (see module docstring).

    Safeguarded Newton (rtsafe): the bracket [w* - c T_max, w* + c T_max] always holds the root;
    a Newton step that leaves it or does not halve the previous step is replaced by bisection, so
    the iteration converges even where F is not smooth (|w|^b4 at w = 0, relay-like H).
    Converged when the correction is below 1e-9 (1 + |w|) rad/s. Returns (w, T, dT/dw, dT/da,
    iterations) at the returned point; iterations < 0 if the bracket did not shrink to 1e-9 rad/s.
    """
    tb = p[LAW_TMAX_PER_N] * wob
    lo = w_star - c * tb
    hi = w_star + c * tb
    inv_dt = 1.0 / dt
    w = min(max(w_guess, lo), hi)
    dx_old = hi - lo
    for it in range(_NEWTON_MAX_IT):
        t, t_w, t_a = _law_with_slope(p, w, (w - w_prev) * inv_dt, wob)
        f = w + c * t - w_star
        if f == 0.0:
            return w, t, t_w, t_a, it + 1
        if f > 0.0:
            hi = w
        else:
            lo = w
        slope = 1.0 + c * (t_w + t_a * inv_dt)  # dF/dw, a = (w - w_prev)/dt
        step = f / slope if slope > 0.0 else 2.0 * dx_old
        w_new = w - step
        if not (lo < w_new < hi) or abs(step) > 0.5 * dx_old:
            w_new = 0.5 * (lo + hi)
            step = w - w_new
        dx_old = abs(step)
        if dx_old <= 1e-9 * (1.0 + abs(w)):
            # converged (Newton: the error of w is ~ the last correction). Return the evaluated
            # point, so the published T = T(w, a) exactly; |F(w)| <= 1e-9 rad/s.
            return w, t, t_w, t_a, it + 1
        w = w_new
    t, t_w, t_a = _law_with_slope(p, w, (w - w_prev) * inv_dt, wob)
    return w, t, t_w, t_a, (_NEWTON_MAX_IT if hi - lo < 1e-9 else -1)


@numba.njit(cache=True, nogil=True, inline="always")
def _top_drive_accel(omega, omega_set, tau, a_max, dt):
    a = (omega_set - omega) / max(tau, dt)
    return min(max(a, -a_max), a_max)


def _advance(q, v, s, status, stats, kk, dd, phib, phit, r, romc, p, dt, n_steps, scheme,
             td_tau, td_amax, rec, rec_every):
    """Advance every point with status OK by n_steps (see module docstring for the layouts).

    q, v: (P, m) modal coordinates/velocities; s: (P, S_SIZE); status: (P,) int; stats:
    (P, ST_SIZE); kk, dd, phib, phit, r: (m,) ROM arrays; romc: (ROM_SIZE,); p: (LAW_SIZE,);
    rec: (n_records, P, CH_SIZE), written every ``rec_every`` steps (n_records may be 0).
    """
    n_points, m = q.shape
    n_rec = rec.shape[0]
    inv = np.empty(m)
    for j in range(m):
        inv[j] = 1.0 / (1.0 + dt * dd[j])
    c = 0.0
    for j in range(m):
        c += dt * phib[j] * phib[j] * inv[j]
    for ip in numba.prange(n_points):
        if status[ip] != STATUS_OK:
            continue
        qp = q[ip]
        vp = v[ip]
        t = s[ip, S_TIME]
        theta = s[ip, S_THETA_TOP]
        om = s[ip, S_OMEGA_TOP]
        om_set = s[ip, S_OMEGA_SET]
        wob = s[ip, S_WOB] * s[ip, S_ROCK_FACTOR]  # T is linear in b0 * WOB (Eq. 11, 12)
        w = s[ip, S_BIT_SPEED]
        acc = s[ip, S_BIT_ACCEL]
        torque = s[ip, S_BIT_TORQUE]
        om_dot = s[ip, S_OMEGA_TOP_DOT]
        t_w = s[ip, S_BIT_DTDW]
        t_a = s[ip, S_BIT_DTDA]
        wmin = stats[ip, ST_MIN_BIT_SPEED]
        wmax = stats[ip, ST_MAX_BIT_SPEED]
        nst = stats[ip, ST_STEPS]
        sum_t = stats[ip, ST_SUM_BIT_TORQUE]
        sum_w = stats[ip, ST_SUM_BIT_SPEED]
        n_it = stats[ip, ST_SOLVER_ITERATIONS]
        bad = STATUS_OK
        for i in range(n_steps):
            om_dot = _top_drive_accel(om, om_set, td_tau, td_amax, dt)
            om_new = om + dt * om_dot
            if scheme == SCHEME_PAPER:
                torque = law_torque(p, w, acc, wob)            # T(q'_i, q''_i)
                dv_bit = 0.0
                for j in range(m):
                    vj = vp[j]
                    vn = vj + dt * (-phib[j] * torque - dd[j] * vj - kk[j] * qp[j] - r[j] * om_dot)
                    qp[j] += dt * vj                             # step 2 uses q'_i
                    dv_bit += phib[j] * (vn - vj)
                    vp[j] = vn
                acc = dv_bit / dt + om_dot                       # step 3
                w_new = om_new
                for j in range(m):
                    w_new += phib[j] * vp[j]
            else:
                w_star = om_new
                for j in range(m):
                    vp[j] = (vp[j] - dt * (kk[j] * qp[j] + r[j] * om_dot)) * inv[j]
                    w_star += phib[j] * vp[j]
                # first guess: the law linearised about the previous step's (w, a), which makes
                # one Newton evaluation enough wherever the law is smooth
                lin = t_w + t_a / dt
                den = 1.0 + c * lin
                guess = w_star - c * torque
                if den > 0.5:
                    guess = (w_star - c * (torque - t_a * acc) + c * lin * w) / den
                w_new, torque, t_w, t_a, its = solve_bit_speed(p, w_star, c, w, wob, dt, guess)
                if its < 0:
                    bad = STATUS_NO_ROOT
                n_it += abs(its)
                for j in range(m):
                    vp[j] -= dt * phib[j] * inv[j] * torque
                    qp[j] += dt * vp[j]
                acc = (w_new - w) / dt
            w = w_new
            om = om_new
            theta += dt * om
            t += dt
            if not (math.isfinite(w) and math.isfinite(torque)):
                bad = STATUS_NONFINITE
            elif abs(w) > SPEED_LIMIT_RAD_S:
                bad = STATUS_RUNAWAY
            if w < wmin:
                wmin = w
            if w > wmax:
                wmax = w
            nst += 1.0
            sum_t += torque
            sum_w += w
            if n_rec > 0 and (i + 1) % rec_every == 0:
                k = (i + 1) // rec_every - 1
                if k < n_rec:
                    u_bit = 0.0
                    u_top = 0.0
                    for j in range(m):
                        u_bit += phib[j] * qp[j]
                        u_top += phit[j] * qp[j]
                    u_top -= romc[ROM_STATIC_T] * torque + romc[ROM_STATIC_W] * om_dot
                    rec[k, ip, CH_TIME] = t
                    rec[k, ip, CH_TOP_SPEED] = om
                    rec[k, ip, CH_BIT_ANGLE] = theta + u_bit
                    rec[k, ip, CH_BIT_SPEED] = w
                    rec[k, ip, CH_BIT_ACCEL] = acc
                    rec[k, ip, CH_BIT_TORQUE] = torque
                    rec[k, ip, CH_SURFACE_TORQUE] = -romc[ROM_K_TOP] * u_top
            if bad != STATUS_OK:
                break
        status[ip] = bad
        s[ip, S_TIME] = t
        s[ip, S_THETA_TOP] = theta
        s[ip, S_OMEGA_TOP] = om
        s[ip, S_OMEGA_TOP_DOT] = om_dot
        s[ip, S_BIT_SPEED] = w
        s[ip, S_BIT_ACCEL] = acc
        s[ip, S_BIT_TORQUE] = torque
        s[ip, S_BIT_DTDW] = t_w
        s[ip, S_BIT_DTDA] = t_a
        stats[ip, ST_MIN_BIT_SPEED] = wmin
        stats[ip, ST_MAX_BIT_SPEED] = wmax
        stats[ip, ST_STEPS] = nst
        stats[ip, ST_SUM_BIT_TORQUE] = sum_t
        stats[ip, ST_SUM_BIT_SPEED] = sum_w
        stats[ip, ST_SOLVER_ITERATIONS] = n_it


def _renamed(fn, name: str):
    """Copy of ``fn`` under another name. numba's on-disk cache is keyed by the function's
    qualified name and ignores the ``parallel`` flag, so the two compilations need two names."""
    f = types.FunctionType(fn.__code__, fn.__globals__, name, fn.__defaults__, fn.__closure__)
    f.__qualname__ = name
    return f


# One source, two compilations: serial (low call overhead, for P = 1) and multi-threaded.
advance_serial = numba.njit(cache=True, nogil=True)(_renamed(_advance, "_advance_serial"))
advance_parallel = numba.njit(cache=True, nogil=True, parallel=True)(
    _renamed(_advance, "_advance_parallel"))
