"""Speed and memory of the VB learner at the paper's scale (prints figures; not a test).

Sizes (issue 2): N=124 sequences, T=500 steps, V=14, H=35, K=50 components. Prints, measured in the same run:

- the machine's large-DGEMM rate (numpy ``@`` on 3000 x 3000, best of 3);
- one VB E-step and one full VB iteration with all K components alive, split into its parts, threaded as fit()
  does it and in one thread, with the achieved GFLOP/s from an operation count of the kernels;
- one component's batched smoothing of all N sequences against the straightforward per-sequence reference
  smoother (``kalman_smoother_reference``), and their ratio;
- peak traced memory (tracemalloc) of one iteration and the process's peak RSS.

- a short real ``fit`` (``--fit-iterations`` iterations from K components): wall time and peak memory.

Usage: ``python benchmarks/bench_learn.py [--T 500] [--K 50] [--reference-sequences 124] [--fit-iterations 10]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import time
import tracemalloc

import numpy as np
import scipy.optimize  # noqa: F401  (its one-off import, ~0.2 s, would otherwise land in the first q(Theta) timing)

from balero.learn import BayesianLGSSMMixture, assignments, parameters
from balero.learn import engine
from balero.learn.settings import fit_settings
from balero.learn.data import fit_standardisation, pack_sequences
from balero.learn.smoother import kalman_smoother_reference, shared_covariances, smoothed_means
from balero.learn.statistics import sufficient_statistics


def dgemm_rate(n=3000, repeats=3) -> float:
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(n, n)), rng.normal(size=(n, n))
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best / 1e9


def make_data(rng, N, T, V, n_styles=9, H_true=6):
    """N sequences from ``n_styles`` random stable LGSSMs, vectorised over the sequences of a style."""
    seqs = []
    for s in range(n_styles):
        n = N // n_styles + (s < N % n_styles)
        Qm, _ = np.linalg.qr(rng.normal(size=(H_true, H_true)))
        A = Qm @ np.diag(rng.uniform(0.9, 0.99, H_true)) @ Qm.T
        B = rng.normal(size=(V, H_true))
        h = rng.normal(size=(n, H_true))
        X = np.empty((n, T, V))
        for t in range(T):
            if t:
                h = h @ A.T + 0.1 * rng.normal(size=h.shape)
            X[:, t] = h @ B.T + 0.05 * rng.normal(size=(n, V))
        seqs.extend(X)
    return seqs


def flop_count(steps, T, V, H, K, weighted_fraction):
    """Operation count (multiply-add = 2) of one iteration's dominant kernels.

    Covariance pass per (t, k): forward A F A' (4H^3), two SPD inverses via Cholesky + triangular inverse +
    product (2 x 3.3H^3), J_t (4H^3); backward J A F (4H^3), J Sigma J' (4H^3), cross (2H^3): ~25H^3.
    Means per (t, n, k): four H x H products and B'R v (8H^2 + 2VH). Statistics per (t, n) with r_nk > 0:
    Gram (H^2), cross (2H^2), C_B (2VH). These reference counts (the filter-form kernels') define the work, so
    that GFLOP/s compare across versions; :func:`executed_count` is what the present kernels execute.
    """
    cov = 25 * H**3 * T * K
    means = (8 * H**2 + 2 * V * H) * steps * K  # steps = sum of the sequence lengths
    stats = (3 * H**2 + 2 * V * H) * steps * K * weighted_fraction
    return cov, means, stats


def executed_count(steps, V, H, K, weighted_fraction):
    """Flops the present kernels execute for the means and the statistics (the reference count's parts).

    Means per (t, n, k): forward [1, eta, v] @ (1+H+V, H), backward [1, eta, m] @ (2H+1, H), log Z's b'm
    (m @ (H, V+1)). Statistics per (t, n) with r_nk > 0: m' (r m), m_{t-1}' (r m), [v, 1]' (r m), full GEMMs.
    """
    means = 2 * H * ((1 + H + V) + (2 * H + 1) + (V + 1)) * steps * K
    stats = 2 * H * (2 * H + V + 1) * steps * K * weighted_fraction
    return means, stats


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--N", type=int, default=124)
    ap.add_argument("--T", type=int, default=500)
    ap.add_argument("--min-T", type=int, default=None, help="variable lengths: uniform in [min-T, T]")
    ap.add_argument("--V", type=int, default=14)
    ap.add_argument("--H", type=int, default=35)
    ap.add_argument("--K", type=int, default=50)
    ap.add_argument("--batch", type=int, default=8, help="component_batch_size")
    ap.add_argument("--reference-sequences", type=int, default=124)
    ap.add_argument("--fit-iterations", type=int, default=10, help="iterations of the short real fit (0: skip)")
    args = ap.parse_args()
    N, T, V, H, K = args.N, args.T, args.V, args.H, args.K
    lengths_note = f"T={T}" if args.min_T is None else f"T uniform in [{args.min_T}, {T}]"
    print(f"sizes: N={N} {lengths_note} V={V} H={H} K={K} component_batch_size={args.batch}")
    peak_gemm = dgemm_rate()
    print(f"machine large-DGEMM rate (3000^2, numpy @): {peak_gemm:.1f} GFLOP/s")

    rng = np.random.default_rng(0)
    seqs = make_data(rng, N, T, V)
    if args.min_T is not None:
        seqs = [x[: int(L)] for x, L in zip(seqs, rng.integers(args.min_T, T + 1, size=N))]
    est = BayesianLGSSMMixture(n_components=K, hidden_dim=H, component_batch_size=args.batch)
    settings = fit_settings(est)
    data, _ = pack_sequences(seqs, fit_standardisation(seqs))
    t0 = time.perf_counter()
    state = engine.initial_restart(data, settings, K, np.random.default_rng(1))
    print(f"initialisation (delay-embedding PCA, k-means++, first q(Theta)): {time.perf_counter() - t0:.2f} s")
    post, hyper, r = state.post, state.hyper, state.r

    tols = (settings.merge_tol, settings.steady_state_tol)
    workspace = {}  # as in a fit: scratch memory reused by every iteration
    m_all = np.empty((K, T, N, H))
    t = time.perf_counter()
    engine.e_step(data, post, hyper, args.batch, tols, m_all, workspace=workspace)
    print(f"first E-step of a fit (page faults on fresh memory included): {time.perf_counter() - t:.2f} s")

    # --- one E-step, split into the covariance and the mean passes
    t_cov = t_mean = 0.0
    steady = []
    for kb in range(0, K, args.batch):
        sl = slice(kb, min(K, kb + args.batch))
        model = parameters.expected_model(parameters.take(post, sl), parameters.take(hyper, sl))
        t = time.perf_counter()
        shared = shared_covariances(model, data.unique_lengths, merge_tol=tols[0], steady_tol=tols[1])
        t_cov += time.perf_counter() - t
        steady.append(shared.t_steady)
        t = time.perf_counter()
        smoothed_means(model, shared, data.v, data.lengths, time_major=True, out=m_all[sl], workspace=workspace)
        t_mean += time.perf_counter() - t

    # --- one full VB iteration with all K alive (E-step, bound, q(z), statistics, q(Theta), hyperparameters),
    # threaded as fit() does it (engine.FIT_THREADS), and the E-step and statistics once more in one thread
    threads = engine.FIT_THREADS if K * T * N * H >= engine.THREAD_MIN_WORK else 1
    t = time.perf_counter()
    engine.e_step(data, post, hyper, args.batch, tols, m_all, workspace=workspace, n_threads=1)
    t_e1 = time.perf_counter() - t
    timings = {}
    t = time.perf_counter()
    L, sums = engine.e_step(data, post, hyper, args.batch, tols, m_all, workspace=workspace, n_threads=threads)
    timings["E-step (smoother, all components)"] = time.perf_counter() - t
    t = time.perf_counter()
    F = engine.lower_bound(L, r, post, hyper, state.gamma, K, settings.priors)
    timings["bound"] = time.perf_counter() - t
    t = time.perf_counter()
    r_new = assignments.update_responsibilities(L, r, state.gamma, K, "exact").r
    timings["q(z) exact sweep"] = time.perf_counter() - t
    t = time.perf_counter()
    # the initial soft r: all r_nk > 0
    stats = sufficient_statistics(r, m_all, data, sums, workspace=workspace, n_threads=threads)
    timings["statistics (all r_nk > 0)"] = time.perf_counter() - t
    t = time.perf_counter()
    sufficient_statistics(r_new, m_all, data, sums, workspace=workspace, n_threads=threads)
    t_stats_typical = time.perf_counter() - t
    t = time.perf_counter()
    sufficient_statistics(r, m_all, data, sums, workspace=workspace, n_threads=1)
    t_stats1 = time.perf_counter() - t
    t = time.perf_counter()
    post2 = parameters.update_parameters(stats, hyper, settings.priors)
    hyper2 = parameters.update_ard(post2, hyper)
    hyper2 = parameters.update_mu(stats, post2, hyper2, settings.priors)
    assignments.update_concentration(r_new, state.gamma, K)
    timings["q(Theta) + hyperparameters"] = time.perf_counter() - t
    total = sum(timings.values())
    ts = float(np.mean(steady))
    print(f"bound after one E-step: {F:.6g}")
    print(f"Riccati steady state reached at t = {min(steady)}..{max(steady)} of {T} (per component batch)")
    print(f"E-step covariance pass (all {K} components): {t_cov:.2f} s; mean pass: {t_mean:.2f} s (one thread)")
    for name, val in timings.items():
        print(f"  {name:40s} {val:7.2f} s")
    print(f"one VB iteration (all {K} components alive, {threads} threads as in fit): {total:.2f} s   [target <= 2 s]")
    print(
        f"  (in one thread: E-step {t_e1:.2f} s, statistics {t_stats1:.2f} s, so the iteration "
        f"{total - timings['E-step (smoother, all components)'] - timings['statistics (all r_nk > 0)'] + t_e1 + t_stats1:.2f} s;"
        f" statistics with the responsibilities after one q(z) sweep, "
        f"{np.mean(r_new > 0):.0%} of r_nk > 0: {t_stats_typical:.2f} s, so a typical iteration takes "
        f"{total - timings['statistics (all r_nk > 0)'] + t_stats_typical:.2f} s)"
    )
    c_cov, c_mean, c_stats = flop_count(int(data.lengths.sum()), T, V, H, K, weighted_fraction=1.0)
    c_cov_done = c_cov * min(1.0, 2 * ts / T)  # transient forward and backward steps actually computed
    achieved = (c_cov_done + c_mean + c_stats) / total / 1e9
    x_mean, x_stats = executed_count(int(data.lengths.sum()), V, H, K, weighted_fraction=1.0)
    print(
        f"operation count: covariances {c_cov / 1e9:.1f} GFLOP for the full recursion, {c_cov_done / 1e9:.1f} "
        f"executed with the steady state; means {c_mean / 1e9:.1f}; statistics {c_stats / 1e9:.1f} GFLOP "
        f"(the kernels execute {x_mean / 1e9:.1f} and {x_stats / 1e9:.1f})"
    )
    print(
        f"achieved {achieved:.1f} GFLOP/s = {100 * achieved / peak_gemm:.0f}% of DGEMM (mean pass "
        f"{c_mean / t_mean / 1e9:.1f} GFLOP/s; with the full covariance count the iteration does the work of "
        f"{(c_cov + c_mean + c_stats) / total / 1e9:.1f} GFLOP/s)"
    )

    # --- batched vs per-sequence smoothing of one component
    model1 = parameters.expected_model(parameters.take(post, slice(0, 1)), parameters.take(hyper, slice(0, 1)))
    t = time.perf_counter()
    shared1 = shared_covariances(model1, data.unique_lengths)
    batched = smoothed_means(model1, shared1, data.v, data.lengths, time_major=True)
    t_batched = time.perf_counter() - t
    n_ref = min(args.reference_sequences, N)
    t = time.perf_counter()
    for n in range(n_ref):
        ref = kalman_smoother_reference(model1, data.v[: data.lengths[n], n])
    t_ref = (time.perf_counter() - t) * N / n_ref
    err = np.max(np.abs(ref.m - batched.m[0, : data.lengths[n_ref - 1], n_ref - 1]))
    print(
        f"one component, {N} sequences: batched {t_batched:.3f} s, per-sequence reference {t_ref:.2f} s"
        f"{'' if n_ref == N else f' (extrapolated from {n_ref})'}; ratio {t_ref / t_batched:.0f}x "
        f"(max |mean difference| {err:.1e})"
    )
    # --- a real (short) fit: every iteration, pruning included; then the peak memory of a fit's first iterations
    if args.fit_iterations:
        import warnings

        def short_fit(n_iter):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return BayesianLGSSMMixture(
                    n_components=K,
                    hidden_dim=H,
                    max_iter=n_iter,
                    tol=0.0,
                    random_state=0,
                    component_batch_size=args.batch,
                ).fit(seqs)

        t = time.perf_counter()
        fit = short_fit(args.fit_iterations)
        wall = time.perf_counter() - t
        print(
            f"fit(max_iter={args.fit_iterations}) from K={K}: {wall:.1f} s wall "
            f"({wall / (args.fit_iterations + 1):.2f} s per round incl. initialisation), {fit.n_templates_} templates left"
        )
        del fit
        tracemalloc.start()
        short_fit(2)
        _, peak_fit = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        print(
            f"peak traced memory of fit(max_iter=2) from K={K}: {peak_fit / 2**30:.2f} GiB (of which the smoothed "
            f"means {K * T * N * H * 8 / 2**30:.2f} GiB)   [target <= 4 GiB]"
        )
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    print(f"process peak RSS (whole benchmark, two sets of smoothed means alive at once): {rss:.2f} GiB")


if __name__ == "__main__":
    main()
