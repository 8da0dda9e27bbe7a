"""The mean pass as it was before the information-form rewrite (filter form, frozen for the tests).

It runs p_t, f_t and the RTS step of docs/math.md §4 (c) literally and gets log Z from the filter's
1/2 (eta_t' F_t eta_t - p_t' P_t^-1 p_t) terms; :func:`balero.learn.smoother.smoothed_means` must agree with it.
"""

from __future__ import annotations

import numpy as np

from balero.learn.smoother import STEADY_CHUNK, AugmentedLGSSM, SharedCovariances, SmoothedMeans, _buffer, _T, check_model


def filter_form_smoothed_means(
    model: AugmentedLGSSM,
    shared: SharedCovariances,
    v: np.ndarray,
    lengths: np.ndarray,
    *,
    time_major: bool = False,
    out: np.ndarray | None = None,
    workspace: dict | None = None,
) -> SmoothedMeans:
    """Filtered and smoothed means and log Z for all sequences of all components in a batch.

    Sequences are processed sorted by length, longest first, so the sequences still running at step t are a
    prefix and every step is one ``(K, n_t, H) @ (K, H, H)`` product. In the Riccati steady state the gains are
    constant, so only the two recursions p_{t+1} = p_t (P^-1 F A') + c_t and the RTS step stay sequential;
    everything else there is one large GEMM over all (t, n). Pass sequences already sorted (as the estimator
    does) to avoid copies.

    Args:
        model: the component batch.
        shared: :func:`shared_covariances` of ``model`` for these lengths.
        v: (N, T, V) observations (or (T, N, V) with ``time_major=True``), padded past each length (values there
            are ignored).
        lengths: (N,) sequence lengths.
        time_major: whether ``v`` is (T, N, V).
        out: optional (K, T, N, H) buffer for the smoothed means.
        workspace: optional dict in which scratch buffers are kept between calls.

    Returns:
        :class:`SmoothedMeans`, with sequences in the order given.

    Raises:
        ValueError: on inconsistent shapes.
    """
    K, T_mu, H, V = check_model(model)
    lengths = np.asarray(lengths, dtype=np.int64)
    vt = v if time_major else np.swapaxes(v, 0, 1)
    T_pad, N, V_data = vt.shape
    if V_data != V or lengths.shape != (N,) or lengths.max() > T_pad or lengths.min() < 1:
        raise ValueError(f"v has shape {v.shape} and lengths {lengths.shape}, inconsistent with obs_dim={V}")
    order = np.argsort(-lengths, kind="stable")
    permuted = not np.array_equal(order, np.arange(N))
    if permuted:
        vt = vt[:, order]
        lengths = lengths[order]
    T = int(lengths[0])
    group = np.searchsorted(shared.lengths, lengths)
    if not np.array_equal(shared.lengths[np.minimum(group, shared.lengths.size - 1)], lengths):
        raise ValueError("shared covariances were computed for other lengths")
    n_alive = np.sum(lengths[None, :] > np.arange(T + 1)[:, None], axis=1)  # (T+1,) sequences with index t
    ts = min(shared.t_steady, T)

    if out is None or permuted:
        m = np.zeros((K, T_pad, N, H))
    else:
        m = out
        if m.shape != (K, T_pad, N, H):
            raise ValueError(f"out has shape {m.shape}, expected {(K, T_pad, N, H)}")
    m[:, T:] = 0.0
    BRt = _T(np.swapaxes(model.B * model.R[:, :, None], 1, 2))  # (K, V, H): rows of v_t -> B'R v_t
    At = _T(model.A)
    quad = np.zeros((K, N))

    # --- transient region, step by step: t < ts
    p_store = _buffer(workspace, "p_store", (K, ts, N, H))
    p = np.broadcast_to(model.m1[:, None, :], (K, N, H))
    for t in range(ts):
        na, ne = n_alive[t], n_alive[t + 1]  # alive at t; continuing after t: [0, ne)
        pt = p[:, :na]
        p_store[:, t, :na] = pt
        # docs/math.md §4 (c): eta_t = P^-1 p_t + B'R v_t, f_t = F_t eta_t (row-vector form)
        p_pinv = pt @ shared.P_inv[t]
        eta = p_pinv + vt[t, :na] @ BRt
        f = eta @ shared.F[t]
        quad[:, :na] += 0.5 * (np.einsum("knh,knh->kn", eta, f) - np.einsum("knh,knh->kn", pt, p_pinv))
        m[:, t, :na] = f
        if ne < na:  # sequences ending at t use the filtered covariance without S_A
            g = group[ne]
            f_end = eta[:, ne:na] @ shared.F_end[g]
            quad[:, ne:na] += 0.5 * np.einsum("knh,knh->kn", eta[:, ne:na], f_end - f[:, ne:na])
            m[:, t, ne:na] = f_end
        m[:, t, na:] = 0.0
        if ne > 0:
            p = f[:, :ne] @ At + model.mu[:, t + 1][:, None, :]

    # --- steady region, t >= ts: constant P^-1, F, J. Processed in chunks of STEADY_CHUNK steps so that the
    # chunk's arrays stay in cache: the products are one (n0, H) @ (H, H) GEMM per (k, t) (numpy ran them as
    # one tall GEMM 5x slower here), and only p_t and m_t go to main memory.
    p_steady = None
    if ts < T:
        Tp, n0 = T - ts, n_alive[ts]
        Pi, Fs = shared.P_inv[ts], shared.F[ts]
        FA = Fs @ At
        Phi = Pi @ FA  # p_{t+1} = p_t Phi + c_t with c_t = B'R v_t F A' + mu_{t+1}
        p_steady = _buffer(workspace, "p_steady", (K, Tp, n0, H))
        chunk = min(STEADY_CHUNK, Tp)
        b_buf = _buffer(workspace, "b", (K, chunk, n0, H))
        c_buf = _buffer(workspace, "c", (K, chunk, n0, H))
        pc = np.ascontiguousarray(p[:, :n0])  # p_{t0} of the current chunk
        end_groups = [(int(shared.lengths[g]) - 1, g) for g in np.nonzero(shared.lengths - 1 >= ts)[0]]
        for j0 in range(0, Tp, chunk):
            j1 = min(Tp, j0 + chunk)
            t0, t1, Lc = ts + j0, ts + j1, j1 - j0
            b = np.matmul(vt[None, t0:t1, :n0], BRt[:, None], out=b_buf[:, :Lc])  # B'R v_t
            c = np.matmul(b, FA[:, None], out=c_buf[:, :Lc])
            c[:, : min(Lc, T - 1 - t0)] += model.mu[:, t0 + 1 : min(t1 + 1, T)][:, :, None, :]
            P = p_steady[:, j0:j1]
            for j in range(Lc):
                n = n_alive[t0 + j]
                if j:
                    pc = pc[:, :n] @ Phi + c[:, j - 1, :n]
                P[:, j, :n] = pc
                P[:, j, n:] = 0.0  # ended sequences: zero, so that they add nothing below
                b[:, j, n:] = 0.0
            if t1 < T:
                pc = pc[:, : n_alive[t1]] @ Phi + c[:, Lc - 1, : n_alive[t1]]
            p_pinv = np.matmul(P, Pi[:, None], out=c)  # c is no longer needed
            quad[:, :n0] -= 0.5 * np.einsum("ktnh,ktnh->kn", P, p_pinv)
            eta = b
            eta += p_pinv
            f = np.matmul(eta, Fs[:, None], out=m[:, t0:t1, :n0])
            quad[:, :n0] += 0.5 * np.einsum("ktnh,ktnh->kn", eta, f)
            for e, g in end_groups:
                if t0 <= e < t1:
                    rows = np.nonzero(lengths[:n0] == e + 1)[0]
                    eta_e = eta[:, e - t0, rows]
                    f_end = eta_e @ shared.F_end[g]
                    quad[:, rows] += 0.5 * np.einsum("knh,knh->kn", eta_e, f_end - m[:, e, rows])
                    m[:, e, rows] = f_end
        m[:, ts:T, n0:] = 0.0  # sequences that ended before ts (``out`` may hold stale values)

    # --- RTS backward pass for the means (a contiguous running m_{t+1}; strided operands were 3x slower)
    mc = np.ascontiguousarray(m[:, T - 1])
    for t in range(T - 2, -1, -1):
        ne = n_alive[t + 1]
        if ne:
            p_next = p_store[:, t + 1, :ne] if t + 1 < ts else p_steady[:, t + 1 - ts, :ne]
            new = m[:, t, :ne] + (mc[:, :ne] - p_next) @ _T(shared.J[min(t, ts)])
            m[:, t, :ne] = new
        mc = np.ascontiguousarray(m[:, t])
    # -1/2 sum_t v_t' R v_t (padding excluded)
    alive_all = (np.arange(T_pad)[:, None] < lengths[None, :])[:, :, None]
    v2 = np.sum(np.where(alive_all, vt, 0.0) ** 2, axis=0)  # (N, V)
    loglik = quad - 0.5 * (model.R @ v2.T) + shared.loglik_const[group].T
    if permuted:
        inv = np.empty(N, dtype=np.int64)
        inv[order] = np.arange(N)
        m = m[:, :, inv]
        loglik = loglik[:, inv]
        if out is not None:
            out[...] = m
            m = out
    return SmoothedMeans(m=m, loglik=loglik)
