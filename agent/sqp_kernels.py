"""Compiled inner loops of the fast path (``agent/sqp.py``): the rollout with the exact objective,
and the blocked QP's derivatives. The formulas are the ones documented in ``SqpSolver._qp`` and
``SqpSolver._merit``; here they are loops over (step, block) compiled by Numba, because the same
work as some forty NumPy expressions on 121 x 44 arrays was Python overhead, not arithmetic.
The Hessian is built from its structure (``qp_terms``), not as a product of Jacobians.

``cache=True``: compiled once per machine into ``__pycache__`` (or Numba's user cache when that
is read-only), so a process that starts later loads it instead of compiling it again.
``tests/test_sqp.py`` checks both kernels against the NumPy expressions they replace.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

KM = 1000.0  # m per km, as agent.mpc.KM (side rows are in km)


@njit(cache=True)
def rollout(x0x, x0y, x0s, u, dt, v):
    """Headings and positions of the unicycle over the plan (Euler, as the world): (N+1,) each."""
    n = u.size
    sig = np.empty(n + 1)
    x = np.empty(n + 1)
    y = np.empty(n + 1)
    sig[0], x[0], y[0] = x0s, x0x, x0y
    acc = 0.0
    for k in range(n):
        acc += u[k] * dt
        sig[k + 1] = x0s + acc
    ax = 0.0
    ay = 0.0
    for k in range(n):
        ax += v * dt * math.cos(sig[k])
        ay += v * dt * math.sin(sig[k])
        x[k + 1] = x0x + ax
        y[k + 1] = x0y + ay
    return sig, x, y


@njit(cache=True)
def merit(x0x, x0y, x0s, u, dt, v, refx, refy, refs, c_ref, s_ref, wa, wb, wh, r,
          kk, nx, ny, qx, qy, h, slack_w2, slack_w1):
    """Exact scaled objective of controls ``u``, the per-step side slacks (km), and the rollout
    with its along/cross/heading residuals (weights wa, wb, wh per step). ``kk`` empty: no side rows."""
    n = u.size
    sig, x, y = rollout(x0x, x0y, x0s, u, dt, v)
    a = np.empty(n + 1)
    b = np.empty(n + 1)
    es = np.empty(n + 1)
    f = 0.0
    for k in range(n + 1):
        ex = x[k] - refx[k]
        ey = y[k] - refy[k]
        a[k] = c_ref[k] * ex + s_ref[k] * ey
        b[k] = c_ref[k] * ey - s_ref[k] * ex
        es[k] = sig[k] - refs[k]
        f += wa[k] * a[k] * a[k] + wb[k] * b[k] * b[k] + wh[k] * es[k] * es[k]
    du = 0.0
    for k in range(1, n):
        d = u[k] - u[k - 1]
        du += d * d
    f += r * du
    slack = np.zeros(n)
    for i in range(kk.size):
        k = kk[i]
        viol = (h[i] - (nx[i] * (x[k] - qx[i]) + ny[i] * (y[k] - qy[i]))) / KM
        if viol > slack[k - 1]:
            slack[k - 1] = viol
    pen = 0.0
    for k in range(n):
        pen += slack_w2 * slack[k] * slack[k] + slack_w1 * slack[k]
    return f + pen, slack, sig, x, y, a, b, es


@njit(cache=True)
def qp_terms(sig, a, b, es, u, nfix, c_ref, s_ref, wa, wb, wh, r, v, dt, deg,
             starts, lens, exact_hessian, lam_kk, lam_nx, lam_ny, lam,
             kk, nx, ny, qx, qy, h, x, y, umax):
    """The blocked QP's pieces at the current plan (see ``SqpSolver._qp``): the Hessian less its
    constant part Hc, the gradient, the box bounds of the blocked step, the side rows Ar, rhs (km).

    Structure, not matrix products. The Jacobian of the along-track residual at step k against
    block b is alpha_k . psi_kb, with psi_kb = (count, partial sum of CC, of CS) of the block's
    controls acting at k (``SqpSolver._qp``); psi_kb is 0 before the block, a constant Psi_b once
    k is past it, and varies only on the block's own ramp (fewer than len_b steps). So
    sum_k psi_kb' W_k psi_kb'' (W_k = 2 (alpha alpha' + beta beta'), beta the cross-track's) is
    Psi_b . Z_b' for blocks b before b', with Z_b' = (suffix sum of W from past b') Psi_b' plus
    the ramp's terms: O(N + blocks^2) with 3 x 3 suffix sums instead of O(N blocks^2). The convex
    second-order term sum_M c_M Ez[M]' Ez[M] has the same form with scalar weights."""
    n = u.size
    nb = starts.size
    CS = np.empty(n + 1)
    CC = np.empty(n + 1)
    acs = 0.0
    acc = 0.0
    for k in range(n + 1):
        acs += math.sin(sig[k])
        acc += math.cos(sig[k])
        CS[k] = acs
        CC[k] = acc
    nf = n - nfix
    C0 = np.zeros(nf + 1)  # C0[m] = sum of CC[l], l = nfix .. nfix + m - 1 (C1 the same of CS)
    C1 = np.zeros(nf + 1)
    for m in range(nf):
        C0[m + 1] = C0[m] + CC[nfix + m]
        C1[m + 1] = C1[m] + CS[nfix + m]
    al = v * dt * dt * deg
    # per step: W_k (3 x 3, symmetric) and the gradient weights g_k, with their suffix sums
    W = np.zeros((n + 2, 3, 3))
    gw = np.zeros((n + 2, 3))
    SW = np.zeros((n + 2, 3, 3))
    Sg = np.zeros((n + 2, 3))
    al_ = np.empty(3)
    be_ = np.empty(3)
    for k in range(n + 1):
        CSk = CS[k - 1] if k > 0 else 0.0
        CCk = CC[k - 1] if k > 0 else 0.0
        sw = math.sqrt(wa[k])
        swb = math.sqrt(wb[k])
        ca = al * sw
        cb = al * swb
        al_[0] = ca * (s_ref[k] * CCk - c_ref[k] * CSk)
        al_[1] = -ca * s_ref[k]
        al_[2] = ca * c_ref[k]
        be_[0] = cb * (c_ref[k] * CCk + s_ref[k] * CSk)
        be_[1] = -cb * c_ref[k]
        be_[2] = -cb * s_ref[k]
        ra_w = sw * a[k]
        rb_w = swb * b[k]
        for i in range(3):
            gw[k, i] = 2.0 * (al_[i] * ra_w + be_[i] * rb_w)
            for j in range(3):
                W[k, i, j] = 2.0 * (al_[i] * al_[j] + be_[i] * be_[j])
    for k in range(n, -1, -1):
        for i in range(3):
            Sg[k, i] = Sg[k + 1, i] + gw[k, i]
            for j in range(3):
                SW[k, i, j] = SW[k + 1, i, j] + W[k, i, j]
    Psi = np.empty((nb, 3))
    Z = np.zeros((nb, 3))
    Hd = np.zeros((nb, nb))
    gd = np.zeros(nb)
    psi = np.empty(3)
    for bi in range(nb):
        s0 = starts[bi]
        e0 = s0 + lens[bi]
        Psi[bi, 0] = lens[bi]
        Psi[bi, 1] = C0[e0] - C0[s0]
        Psi[bi, 2] = C1[e0] - C1[s0]
        K = min(e0 + 1 + nfix, n + 1)  # from K on, the block is complete: psi = Psi
        diag = 0.0
        for i in range(3):
            zi = 0.0
            for j in range(3):
                zi += SW[K, i, j] * Psi[bi, j]
            Z[bi, i] = zi
            diag += Psi[bi, i] * zi
            gd[bi] += Psi[bi, i] * Sg[K, i]
        for k in range(s0 + 2 + nfix, min(e0 + nfix, n) + 1):  # the ramp: s0 < k - 1 - nfix < e0
            jj = k - 1 - nfix
            psi[0] = jj - s0
            psi[1] = C0[jj] - C0[s0]
            psi[2] = C1[jj] - C1[s0]
            for i in range(3):
                wi = 0.0
                for j in range(3):
                    wi += W[k, i, j] * psi[j]
                Z[bi, i] += wi
                diag += psi[i] * wi
                gd[bi] += psi[i] * gw[k, i]
        Hd[bi, bi] = diag
    for b1 in range(nb):  # block b1 before b2: Psi_b1 . Z_b2
        for b2 in range(b1 + 1, nb):
            hv = Psi[b1, 0] * Z[b2, 0] + Psi[b1, 1] * Z[b2, 1] + Psi[b1, 2] * Z[b2, 2]
            Hd[b1, b2] = hv
            Hd[b2, b1] = hv
    # gradient of the heading residuals (suffix sums) and of the control differences
    wes = np.zeros(n + 2)
    for k in range(n, -1, -1):
        wes[k] = wes[k + 1] + wh[k] * es[k]
    for i in range(nf):
        jj = nfix + i
        if jj == 0:
            dtd = u[0] - u[1] if n > 1 else 0.0
        elif jj == n - 1:
            dtd = u[n - 1] - u[n - 2]
        else:
            dtd = 2.0 * u[jj] - u[jj - 1] - u[jj + 1]
        gd[_block_of(starts, i)] += 2.0 * dt * deg * wes[jj + 1] + 2.0 * r * deg * dtd
    if exact_hessian:
        gx = np.empty(n + 1)
        gy = np.empty(n + 1)
        for k in range(n + 1):
            gx[k] = 2.0 * (wa[k] * a[k] * c_ref[k] - wb[k] * b[k] * s_ref[k])
            gy[k] = 2.0 * (wa[k] * a[k] * s_ref[k] + wb[k] * b[k] * c_ref[k])
        for i in range(lam_kk.size):
            gx[lam_kk[i]] += lam[i] * lam_nx[i] / KM
            gy[lam_kk[i]] += lam[i] * lam_ny[i] / KM
        Sp = np.zeros(n + 2)
        Sx = np.zeros(n + 2)
        Sy = np.zeros(n + 2)
        for k in range(n, -1, -1):
            CSk = CS[k - 1] if k > 0 else 0.0
            CCk = CC[k - 1] if k > 0 else 0.0
            Sp[k] = Sp[k + 1] + gx[k] * CCk + gy[k] * CSk
            Sx[k] = Sx[k + 1] + gx[k]
            Sy[k] = Sy[k + 1] + gy[k]
        G = np.empty(n + 1)
        G[n] = 0.0
        for m in range(n):
            G[m] = Sp[m + 2] - CC[m] * Sx[m + 2] - CS[m] * Sy[m + 2]
        kc = -v * dt ** 3 * deg * deg
        cp = np.zeros(n + 1)  # max(c_M, 0), M = 0..n-1, and its suffix sums
        for m in range(n):
            cp[m] = max(kc * (G[m] - G[m + 1]), 0.0)
        Sc = np.zeros(n + 1)
        for m in range(n - 1, -1, -1):
            Sc[m] = Sc[m + 1] + cp[m]
        # Ez[M, b] = clip(M - nfix + 1, s, e) - s: len_b from M = e + nfix - 1 on, a ramp before
        ze = np.zeros(nb)
        for bi in range(nb):
            s0 = starts[bi]
            e0 = s0 + lens[bi]
            L = min(max(e0 + nfix - 1, 0), n)
            zb = Sc[L] * lens[bi]
            diag = Sc[L] * lens[bi] * lens[bi]
            for m in range(max(s0 + nfix, 0), min(e0 + nfix - 1, n)):  # s0 < m - nfix + 1 < e0
                e_ = m - nfix + 1 - s0
                zb += cp[m] * e_
                diag += cp[m] * e_ * e_
            ze[bi] = zb
            Hd[bi, bi] += diag
        for b1 in range(nb):
            for b2 in range(b1 + 1, nb):
                hv = lens[b1] * ze[b2]
                Hd[b1, b2] += hv
                Hd[b2, b1] += hv
    lo = np.empty(nb)
    hi = np.empty(nb)
    for bi in range(nb):
        lo_b = -1e300
        hi_b = 1e300
        for i in range(starts[bi], starts[bi] + lens[bi]):
            lo_b = max(lo_b, (-umax - u[nfix + i]) / deg)
            hi_b = min(hi_b, (umax - u[nfix + i]) / deg)
        lo[bi] = lo_b
        hi[bi] = hi_b
    nr = kk.size
    Ar = np.zeros((nr, nb))
    rhs = np.empty(nr)
    for i in range(nr):
        k = kk[i]
        CSk = CS[k - 1] if k > 0 else 0.0
        CCk = CC[k - 1] if k > 0 else 0.0
        p0 = ny[i] * CCk - nx[i] * CSk
        lim = k - 1 - nfix
        for bi in range(nb):  # blocks in order: complete (Psi), the one on its ramp, then none
            s0 = starts[bi]
            if lim <= s0:
                break
            if lim >= s0 + lens[bi]:
                Ar[i, bi] = al / KM * (p0 * Psi[bi, 0] - ny[i] * Psi[bi, 1] + nx[i] * Psi[bi, 2])
            else:
                Ar[i, bi] = al / KM * (p0 * (lim - s0) - ny[i] * (C0[lim] - C0[s0]) + nx[i] * (C1[lim] - C1[s0]))
        rhs[i] = (h[i] - (nx[i] * (x[k] - qx[i]) + ny[i] * (y[k] - qy[i]))) / KM
    return Hd, gd, lo, hi, Ar, rhs


@njit(cache=True)
def _block_of(starts, i):
    """Index of the move block holding free control ``i`` (``starts`` ascending, starts[0] = 0)."""
    lo_, hi_ = 0, starts.size - 1
    while lo_ < hi_:
        mid = (lo_ + hi_ + 1) // 2
        if starts[mid] <= i:
            lo_ = mid
        else:
            hi_ = mid - 1
    return lo_


@njit(cache=True)
def soft_rows(idx, step, soft, primary, Ar, rhs, value, ws_r, qp_inf):
    """One round of ``SqpSolver._solve_qp_substituted`` before DAQP: the included rows ``idx``
    written against their step's slack. Picks the primary (largest ``value``, first on ties) of
    each soft step that has none (``primary`` in place); a soft step's other rows become
    ``(A_r - A_p) dz >= rhs_r - rhs_p`` and its primary ``A_p dz <= rhs_p``.
    Returns the rows' steps, which are primaries, A, b, the lower and upper bounds, and DAQP's
    warm flags (a primary is tight, flag 1, where its row was active)."""
    nr = idx.size
    st = np.empty(nr, dtype=np.int64)
    for i in range(nr):
        st[i] = step[idx[i]]
    for i in range(nr):  # primaries of soft steps without one: the first row of largest value
        k = st[i]
        if soft[k] and primary[k] < 0:
            best = idx[i]
            for m in range(i + 1, nr):
                if st[m] == k and value[idx[m]] > value[best]:
                    best = idx[m]
            primary[k] = best
    nb = Ar.shape[1]
    is_prim = np.zeros(nr, dtype=np.bool_)
    A = np.empty((nr, nb))
    b = np.empty(nr)
    bl = np.empty(nr)
    bu = np.empty(nr)
    sense = np.empty(nr, dtype=np.int32)
    for i in range(nr):
        r = idx[i]
        k = st[i]
        prev = ws_r[r]
        if soft[k] and primary[k] == r:
            is_prim[i] = True
            A[i, :] = Ar[r, :]
            b[i] = rhs[r]
            bl[i] = -qp_inf
            bu[i] = b[i]
            sense[i] = 1 if prev != 0 else 0
        elif soft[k]:
            p = primary[k]
            A[i, :] = Ar[r, :] - Ar[p, :]
            b[i] = rhs[r] - rhs[p]
            bl[i] = b[i]
            bu[i] = qp_inf
            sense[i] = prev
        else:
            A[i, :] = Ar[r, :]
            b[i] = rhs[r]
            bl[i] = b[i]
            bu[i] = qp_inf
            sense[i] = prev
    return st, is_prim, A, b, bl, bu, sense


@njit(cache=True)
def soft_rows_after(lam, flags, z, idx, st, is_prim, A, b, n, soft, primary, ws_r, ws_in,
                    Ar, rhs, step, w1, w2, row_tol):
    """One round of ``SqpSolver._solve_qp_substituted`` after DAQP, given the side rows'
    multipliers ``lam`` and flags: each soft step's slack S at ``z``, the rows' multipliers in the
    explicit-slack form, the new working flags (``ws_r`` in place). Then the switches, in place:
    soft steps whose S reached 0 become hard, hard steps whose rows carry more than w1 become
    soft, omitted rows that ``z`` violates join (``ws_in``). Returns S by step, the multipliers,
    whether anything switched or joined, and whether omitted rows joined."""
    nr = idx.size
    nrow = rhs.size
    S = np.zeros(n)
    for i in range(nr):
        if is_prim[i]:
            s = b[i]
            for j in range(z.size):
                s -= A[i, j] * z[j]
            S[st[i]] = max(s, 0.0)
    lam_r = np.zeros(nrow)
    tot = np.zeros(n)
    for i in range(nr):
        if not soft[st[i]]:
            lam_r[idx[i]] = lam[i]
        elif not is_prim[i]:
            lam_r[idx[i]] = lam[i]
            tot[st[i]] += lam[i]
    for i in range(nr):
        if is_prim[i]:
            k = st[i]
            lam_r[idx[i]] = -(2.0 * w2 * S[k] + w1) - tot[k]
    for r in range(nrow):
        ws_r[r] = 0
    for i in range(nr):
        if is_prim[i]:
            ws_r[idx[i]] = 3 if flags[i] != 0 else 0
        else:
            ws_r[idx[i]] = flags[i]
    again = False
    # hard steps' loads, before any switch (a step is soft or hard for all its rows)
    load = np.zeros(n)
    hard_step = np.zeros(n, dtype=np.bool_)
    for i in range(nr):
        if not soft[st[i]]:
            load[st[i]] += abs(lam[i])
            hard_step[st[i]] = True
    for i in range(nr):  # soft steps whose slack reached 0 (S >= 0 active) become hard
        if is_prim[i] and lam[i] > 0.0:
            soft[st[i]] = False
            primary[st[i]] = -1
            again = True
    for k in range(n):  # hard steps whose rows carry more than w1 become soft
        if hard_step[k] and load[k] > w1 * (1.0 + 1e-9) and not soft[k]:
            soft[k] = True
            again = True
    joined = False
    for r in range(nrow):  # omitted rows the solution violates, against their step's slack
        if ws_in[r]:
            continue
        s = S[step[r]]
        for j in range(z.size):
            s += Ar[r, j] * z[j]
        if s < rhs[r] - row_tol:
            ws_in[r] = True
            joined = True
    return S, lam_r, again or joined, joined


@njit(cache=True)
def rate_feasible(u, start, du, umax, stop):
    """``u`` with each control k in [start, stop) moved into [u_{k-1} - du, u_{k-1} + du] (and
    the box); ``u`` itself when it already is (a copy otherwise)."""
    stop = min(stop, u.size)
    first = max(start, 1)
    for k in range(first, stop):
        if abs(u[k] - u[k - 1]) > du:
            out = u.copy()
            for m in range(k, stop):
                out[m] = min(max(out[m], out[m - 1] - du, -umax), out[m - 1] + du, umax)
            return out
    return u


@njit(cache=True)
def sense_flags(lam):
    """``sqp._sense``: DAQP's working-set flags from its multipliers (1 active, 3 at the lower bound)."""
    out = np.zeros(lam.size, np.int32)
    for i in range(lam.size):
        if lam[i] != 0.0:
            out[i] = 3 if lam[i] < 0.0 else 1
    return out


@njit(cache=True)
def rate_rows_violated(D, dlo, dhi, din, dz, tol):
    """Whether a rate row left out of the QP (``din`` False) is violated by ``dz`` beyond ``tol``
    (``sqp.SqpSolver._rates_violated``; D's rows have at most two nonzero entries, so the sum
    is exact in any order)."""
    for i in range(D.shape[0]):
        if din[i]:
            continue
        step = 0.0
        for j in range(D.shape[1]):
            if D[i, j] != 0.0:
                step += D[i, j] * dz[j]
        if step < dlo[i] - tol or step > dhi[i] + tol:
            return True
    return False
