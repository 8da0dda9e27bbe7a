"""CMA-ES search of a style's nominal via-points against the catch outcome.

Two stages, both driven by the ``cma`` package:

1. :func:`search_nominal`: a robust search against the presenter's forward model
   (:mod:`balero.demos.forward_model`): each candidate is scored on itself and on a fixed set of small
   perturbations (timing and via-point scatter), so the nominal found is one a varied human can still hit.
   Thousands of candidates a second; a style takes seconds.
2. The nominal is then checked (and, if it fails, re-searched with a short CMA-ES whose objective is the
   Drake world's ``min_ball_cup_distance``) by :mod:`balero.demos.generate`'s ``search_nominals``.
"""

from __future__ import annotations

import dataclasses

import cma
import numpy as np

from balero.demos import forward_model, styles

DT = 1e-3
"""Integration step of the forward model during search (s)."""


@dataclasses.dataclass(frozen=True)
class Workspace:
    """Where the cup may go, relative to its start position (m): the arm's comfortable, upright-cup workspace.

    The defaults fit balero.sim's arm (upper arm 0.28 m, forearm 0.26 m, cup 5 cm off the hand) at its default
    posture: its straight-arm reach to the cup frame is 0.51-0.61 m depending on the direction, and above about
    0.45 m over the start (0.15 m over the shoulder) it can no longer hold the cup upright within its joint
    limits (both measured with :class:`balero.demos.ik.CupIK`).

    Attributes:
        shoulder: (3,) shoulder centre relative to the cup's start position (m).
        min_reach: smallest shoulder-to-cup distance (m).
        max_reach: largest shoulder-to-cup distance (m).
        max_height: highest cup offset above the start (m).
        max_acceleration: soft cap on the cup's acceleration (m/s^2).
    """

    shoulder: tuple[float, float, float] = (-0.35, -0.12, 0.30)
    min_reach: float = 0.22
    max_reach: float = 0.53
    max_height: float = 0.45
    max_acceleration: float = 40.0

    def violation(self, paths: np.ndarray) -> np.ndarray:
        """Largest workspace violation (m) per path; `paths` is (P, S, 3) offsets."""
        r = np.linalg.norm(paths - np.asarray(self.shoulder), axis=-1)
        over = np.maximum(np.maximum(r - self.max_reach, self.min_reach - r), paths[..., 2] - self.max_height)
        return np.maximum(over, 0.0).max(axis=-1)

    def project(self, params: styles.StyleParams) -> styles.StyleParams:
        """Moves every via-point of `params` into the workspace (a nominal mapped onto the arm's reach)."""
        shoulder = np.asarray(self.shoulder)
        offsets = params.offsets.copy()
        offsets[:, 2] = np.minimum(offsets[:, 2], self.max_height - 0.02)
        rel = offsets - shoulder
        r = np.linalg.norm(rel, axis=1, keepdims=True)
        rel *= np.clip(r, self.min_reach + 0.02, self.max_reach - 0.02) / r
        return styles.StyleParams(durations=params.durations, offsets=shoulder + rel, rest=params.rest)


def style_bounds(label: int, nominal: styles.StyleParams) -> tuple[np.ndarray, np.ndarray]:
    """The search box of style `label` around `nominal` (layout of ``StyleParams.to_vector``).

    The box is ±0.10 m and ±35 % around the nominal, narrowed where the style's identity needs it: C9 (level
    swing) keeps every height within ±0.03 m of the nominal, so it cannot turn into C8.
    """
    lo, hi = styles.search_bounds(nominal)
    if label == 8:
        z = np.arange(lo.size) % 4 == 3
        centre = nominal.to_vector()[z]
        lo[z], hi[z] = centre - 0.03, centre + 0.03
    return lo, hi


def paths_of(vectors: np.ndarray, rest: float, times: np.ndarray) -> np.ndarray:
    """Cup offset paths (P, S, 3) in m for P search vectors sampled at `times` (s)."""
    return np.stack([styles.sample_path(styles.StyleParams.from_vector(x, rest=rest), times) for x in vectors])


def _perturbations(rng: np.random.Generator, n: int, n_via: int, timing_cv: float, scatter: float):
    scale = 1.0 + timing_cv * rng.standard_normal((n, n_via))
    shift = scatter * rng.standard_normal((n, n_via, 3))
    return scale, shift


def robust_cost(vectors: np.ndarray, rest: float, geometry: forward_model.CupBallGeometry,
                workspace: Workspace, perturb: tuple[np.ndarray, np.ndarray] | None = None,
                horizon: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """Scores candidates on the forward model, averaged over perturbed copies.

    Args:
        vectors: (P, n_via * 4) search vectors.
        rest: rest time (s).
        geometry: cup, string and ball sizes.
        workspace: reach shell and acceleration cap.
        perturb: (scale (M, n_via), shift (M, n_via, 3)) applied to each candidate; None for none.
        horizon: time simulated after the settle knot (s).

    Returns:
        (cost (P,), catch rate (P,)) where the catch rate is over the perturbed copies (or the candidate).
    """
    vectors = np.atleast_2d(vectors)
    n_cand, n_par = vectors.shape
    n_via = n_par // 4
    variants = [vectors]
    if perturb is not None and len(perturb[0]) == 0:
        perturb = None
    if perturb is not None:
        scale, shift = perturb
        for s, d in zip(scale, shift):
            v = vectors.reshape(n_cand, n_via, 4).copy()
            v[:, :, 0] *= s
            v[:, :, 1:] += d
            variants.append(v.reshape(n_cand, n_par))
    allv = np.concatenate(variants)
    t_end = rest + allv.reshape(len(allv), n_via, 4)[:, :, 0].sum(1).max() + styles.SETTLE_TIME + horizon
    times = np.arange(0.0, t_end, DT)
    paths = paths_of(allv, rest, times)
    pred = forward_model.predict(paths, DT, geometry)
    cost = pred.cost().reshape(len(variants), n_cand)
    caught = pred.caught.reshape(len(variants), n_cand)
    accel = np.abs(np.diff(paths, 2, axis=1) / DT**2).max(axis=(1, 2)).reshape(len(variants), n_cand)
    reach = workspace.violation(paths).reshape(len(variants), n_cand)
    penalty = 0.001 * np.maximum(accel - workspace.max_acceleration, 0) + 2.0 * reach
    total = (cost + penalty).mean(axis=0)
    rate = caught[1:].mean(axis=0) if perturb is not None else caught[0].astype(float)
    return total, rate


def search_nominal(label: int, start: styles.StyleParams, *,
                   geometry: forward_model.CupBallGeometry = forward_model.CupBallGeometry(),
                   workspace: Workspace = Workspace(), generations: int = 40, popsize: int = 14,
                   n_perturb: int = 8, timing_cv: float = 0.02, scatter: float = 0.01,
                   random_state: int | np.random.Generator | None = 0,
                   progress=None) -> tuple[styles.StyleParams, dict]:
    """Finds a robust nominal for one style with CMA-ES on the forward model.

    Args:
        label: style 0..8.
        start: the initial nominal (e.g. Appendix A's), also the centre of the search box.
        geometry: cup, string and ball sizes.
        workspace: reach shell and acceleration cap.
        generations: CMA-ES iterations, default 40.
        popsize: CMA-ES population, default 14.
        n_perturb: perturbed copies per candidate, default 8 (common to all candidates of a generation).
        timing_cv: relative timing noise of the copies, default 0.02.
        scatter: via-point scatter of the copies (m), default 0.01.
        random_state: seed or generator for CMA-ES and the perturbations.
        progress: optional callable(generation, best_cost) for progress reporting.

    Returns:
        (nominal, info) with ``info`` holding the best cost, its robust catch rate and the evaluations used.
    """
    rng = np.random.default_rng(random_state)
    lo, hi = style_bounds(label, start)
    span = hi - lo
    x0 = (start.to_vector() - lo) / span
    es = cma.CMAEvolutionStrategy(np.clip(x0, 0, 1), 0.12, {
        "popsize": popsize, "bounds": [0, 1], "seed": int(rng.integers(1, 2**31 - 1)),
        "verbose": -9, "maxiter": generations})
    n_via = start.n_via
    best = (np.inf, start.to_vector(), 0.0)
    n_eval = 0
    for gen in range(generations):
        xs = np.array(es.ask())
        vecs = lo + xs * span
        # Always rescore the incumbent with this generation's perturbations: fair comparison.
        cand = np.vstack([vecs, best[1]])
        cost, rate = robust_cost(cand, start.rest, geometry, workspace,
                                 _perturbations(rng, n_perturb, n_via, timing_cv, scatter))
        n_eval += cand.shape[0] * (n_perturb + 1)
        es.tell(list(xs), list(cost[:-1]))
        i = int(np.argmin(cost))
        best = (cost[i], cand[i], rate[i])
        if progress is not None:
            progress(gen, best[0])
        if es.stop():
            break
    final_cost, final_rate = robust_cost(best[1][None], start.rest, geometry, workspace,
                                         _perturbations(np.random.default_rng(12345), 32, n_via,
                                                        timing_cv, scatter))
    nominal = styles.StyleParams.from_vector(best[1], rest=start.rest)
    return nominal, {"cost": float(final_cost[0]), "robust_catch_rate": float(final_rate[0]),
                     "evaluations": n_eval, "generations": gen + 1}


def _search_style(args):
    label, generations, seed, workspace = args
    start = workspace.project(styles.appendix_a_nominal(label))
    best = None
    for restart in range(2):
        nominal, info = search_nominal(label, start, workspace=workspace, generations=generations, popsize=16,
                                       n_perturb=6, random_state=np.random.SeedSequence([seed, label, restart]))
        if best is None or info["cost"] < best[1]["cost"]:
            best = (nominal, info)
    nominal, info = best
    info["drake"] = check_in_drake(nominal)
    return label, nominal, info


def check_in_drake(nominal: styles.StyleParams) -> dict:
    """Executes a nominal (no variability, no noise) in the Drake world without correction.

    Returns:
        ``{"ik_feasible", "caught", "min_ball_cup_distance"}``.
    """
    from balero import sim
    from balero.demos import generate, variability

    quiet = variability.VariabilityModel(motor_noise=0.0)
    intent = variability.Intent(params=nominal, start_offset=np.zeros(3), posture_offset=np.zeros(7),
                                noise_seed=0, tempo=1.0, gains=np.ones(3))
    plan, _, _ = generate.plan_commanded(nominal, intent, quiet)
    result = sim.simulate_episode((plan.times, plan.q), correction=False)
    return {"ik_feasible": bool(plan.feasible()), "caught": bool(result.caught),
            "min_ball_cup_distance": float(result.min_ball_cup_distance)}


def search_all(labels, *, generations: int = 60, seed: int = 0, jobs: int = 1, progress: bool = True,
               workspace: Workspace = Workspace()) -> tuple[dict[int, styles.StyleParams], dict]:
    """Searches the nominals of several styles (in parallel over styles) and checks each in Drake.

    Each style starts from the notes' Appendix A nominal projected into the arm's workspace
    (:meth:`Workspace.project`) and keeps the better of two CMA-ES restarts of :func:`search_nominal`.

    Returns:
        (label -> nominal, info with per-style ``scores``: forward-model cost, robust catch rate, evaluations,
        and the Drake check).
    """
    import concurrent.futures

    tasks = [(int(k), generations, seed, workspace) for k in labels]
    out = {}
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(tasks), desc="nominals", unit="style")
    if jobs <= 1:
        results = map(_search_style, tasks)
    else:
        pool = concurrent.futures.ProcessPoolExecutor(max_workers=jobs)
        results = (f.result() for f in concurrent.futures.as_completed([pool.submit(_search_style, t)
                                                                         for t in tasks]))
    for label, nominal, info in results:
        out[label] = (nominal, info)
        if bar is not None:
            bar.update(1)
    if jobs > 1:
        pool.shutdown()
    if bar is not None:
        bar.close()
    info = {"source": (f"balero.demos.search.search_all: CMA-ES on the forward model from Appendix A projected into "
                       f"the workspace; best of 2 restarts, {generations} generations, popsize 16, 6 perturbed "
                       f"copies (2 % timing, 1 cm); seed {seed}"),
            "scores": {str(k): v[1] for k, v in sorted(out.items())}}
    return {k: v[0] for k, v in out.items()}, info
