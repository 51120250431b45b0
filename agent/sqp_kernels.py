"""Compiled inner loops of the fast path (``agent/sqp.py``): the rollout with the exact objective,
and the blocked QP's derivatives. The formulas are the ones documented in ``SqpSolver._qp`` and
``SqpSolver._merit``; here they are loops over (step, block) compiled by Numba, because the same
work as some forty NumPy expressions on 121 x 44 arrays was Python overhead, not arithmetic.
The products of the Hessian (R^T R) stay in NumPy (BLAS), fed one stacked matrix.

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
def merit(x0x, x0y, x0s, u, dt, v, refx, refy, refs, c_ref, s_ref, w, r, cross_ratio,
          kk, nx, ny, qx, qy, h, slack_w2, slack_w1):
    """Exact scaled objective of controls ``u``, the per-step side slacks (km), and the rollout
    with its along/cross/heading residuals. ``kk`` empty: no side rows."""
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
        f += w[k] * (a[k] * a[k] + cross_ratio * b[k] * b[k] + es[k] * es[k])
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
def qp_terms(sig, a, b, es, u, nfix, c_ref, s_ref, w, r, cross_ratio, v, dt, deg,
             starts, lens, exact_hessian, lam_kk, lam_nx, lam_ny, lam,
             kk, nx, ny, qx, qy, h, x, y, umax):
    """The blocked QP's pieces at the current plan (see ``SqpSolver._qp``):

    R, stacked so that the Hessian is R^T R + Hc: the along- and cross-track residuals'
    Jacobians times sqrt(2), then sqrt(c_M) Ez[M] for the convex second-order terms;
    the gradient; the box bounds of the blocked step; and the side rows Ar, rhs (km)."""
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
    # C0[m] = sum of CC[l], l = nfix .. nfix + m - 1 (C1 the same of CS)
    nf = n - nfix
    C0 = np.zeros(nf + 1)
    C1 = np.zeros(nf + 1)
    for m in range(nf):
        C0[m + 1] = C0[m] + CC[nfix + m]
        C1[m + 1] = C1[m] + CS[nfix + m]
    al = v * dt * dt * deg
    scr = math.sqrt(cross_ratio)
    sq2 = math.sqrt(2.0)
    R = np.zeros((2 * (n + 1) + n, nb))
    gd = np.zeros(nb)
    for k in range(n + 1):
        CSk = CS[k - 1] if k > 0 else 0.0
        CCk = CC[k - 1] if k > 0 else 0.0
        sw = math.sqrt(w[k])
        ca = al * sw
        cb = scr * ca
        pa = ca * (s_ref[k] * CCk - c_ref[k] * CSk)
        pb = cb * (c_ref[k] * CCk + s_ref[k] * CSk)
        ra_w = sw * a[k]
        rb_w = scr * sw * b[k]
        lim = k - 1 - nfix  # the position at k depends on the free controls j < k - 1 - nfix
        for bi in range(nb):
            s0 = starts[bi]
            j = min(max(lim, s0), s0 + lens[bi])
            if j == s0:
                continue
            cnt = j - s0
            sp0 = C0[j] - C0[s0]
            sp1 = C1[j] - C1[s0]
            ra = pa * cnt - ca * s_ref[k] * sp0 + ca * c_ref[k] * sp1
            rb = pb * cnt - cb * c_ref[k] * sp0 - cb * s_ref[k] * sp1
            R[k, bi] = sq2 * ra
            R[n + 1 + k, bi] = sq2 * rb
            gd[bi] += 2.0 * (ra * ra_w + rb * rb_w)
    # gradient of the heading residuals (suffix sums) and of the control differences
    wes = np.zeros(n + 2)
    for k in range(n, -1, -1):
        wes[k] = wes[k + 1] + w[k] * es[k]
    for i in range(nf):
        jj = nfix + i
        if jj == 0:
            dtd = u[0] - u[1] if n > 1 else 0.0
        elif jj == n - 1:
            dtd = u[n - 1] - u[n - 2]
        else:
            dtd = 2.0 * u[jj] - u[jj - 1] - u[jj + 1]
        gfree = 2.0 * dt * deg * wes[jj + 1] + 2.0 * r * deg * dtd
        # the block of free control i
        bi = _block_of(starts, i)
        gd[bi] += gfree
    if exact_hessian:
        gx = np.empty(n + 1)
        gy = np.empty(n + 1)
        for k in range(n + 1):
            gx[k] = 2.0 * w[k] * (a[k] * c_ref[k] - cross_ratio * b[k] * s_ref[k])
            gy[k] = 2.0 * w[k] * (a[k] * s_ref[k] + cross_ratio * b[k] * c_ref[k])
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
        for m in range(n):
            c = kc * (G[m] - G[m + 1])
            if c <= 0.0:
                continue
            sc = math.sqrt(c)
            lim = m - nfix + 1  # Ez[m, b]: how many of block b's controls are <= m
            for bi in range(nb):
                s0 = starts[bi]
                e = min(max(lim, s0), s0 + lens[bi]) - s0
                if e > 0:
                    R[2 * (n + 1) + m, bi] = sc * e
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
        for bi in range(nb):
            s0 = starts[bi]
            j = min(max(lim, s0), s0 + lens[bi])
            if j == s0:
                continue
            sp0 = C0[j] - C0[s0]
            sp1 = C1[j] - C1[s0]
            Ar[i, bi] = al / KM * (p0 * (j - s0) - ny[i] * sp0 + nx[i] * sp1)
        rhs[i] = (h[i] - (nx[i] * (x[k] - qx[i]) + ny[i] * (y[k] - qy[i]))) / KM
    return R, gd, lo, hi, Ar, rhs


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
