"""CMA-ES search of a style's nominal via-points against the catch outcome.

Two stages, both driven by the ``cma`` package:

1. :func:`search_nominal`: a robust search against the presenter's forward model
   (:mod:`balero.ballistics`): each candidate is scored on itself and on a fixed set of small
   perturbations (timing and via-point scatter), so the nominal found is one a varied human can still hit.
   Thousands of candidates a second; a style takes seconds.
2. :func:`refine_in_drake`: a short CMA-ES from that nominal whose objective is the Drake world itself: each
   candidate is planned with the presenter's IK and executed by ``balero.sim.simulate_episode`` (no
   correction), with a few perturbed copies, and scored by whether it catches and how close the ball came.
   About 1.3 s of CPU per episode, so a few minutes per style.
"""

from __future__ import annotations

import cma
import numpy as np

from balero import ballistics
from balero.ballistics import DT
from balero.cma_seeding import cma_options
from balero.demos import styles
from balero.demos.styles import Workspace

def style_bounds(label: int, nominal: styles.StyleParams) -> tuple[np.ndarray, np.ndarray]:
    """The search box of style `label` around `nominal` (layout of ``StyleParams.to_vector``).

    The box is ±0.10 m and ±35 % around the nominal, narrowed where the style's identity needs it: C9 (level
    swing) keeps every height within ±0.03 m of the nominal, so it cannot turn into C8; C3 (sideways loop) keeps
    every forward offset within ±``C3_MAX_FORWARD`` of the start, so its loop stays in the sideways-vertical
    plane and it cannot drift into a forward-backward swing like C8.
    """
    lo, hi = styles.search_bounds(nominal)
    column = np.arange(lo.size) % 4
    if label == 8:
        z = column == 3
        centre = nominal.to_vector()[z]
        lo[z], hi[z] = centre - 0.03, centre + 0.03
    if label == 2:
        x = column == 1
        lo[x], hi[x] = -C3_MAX_FORWARD, C3_MAX_FORWARD
    return lo, hi


C3_MAX_FORWARD = 0.03
"""Largest forward (x) via-point offset of C3's loop (m)."""


def paths_of(vectors: np.ndarray, rest: float, times: np.ndarray) -> np.ndarray:
    """Cup offset paths (P, S, 3) in m for P search vectors sampled at `times` (s)."""
    return np.stack([styles.sample_path(styles.StyleParams.from_vector(x, rest=rest), times) for x in vectors])


def _perturbations(rng: np.random.Generator, n: int, n_via: int, timing_cv: float, scatter: float):
    scale = 1.0 + timing_cv * rng.standard_normal((n, n_via))
    shift = scatter * rng.standard_normal((n, n_via, 3))
    return scale, shift


def robust_cost(vectors: np.ndarray, rest: float, geometry: ballistics.CupBallGeometry,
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
    pred = ballistics.predict(paths, DT, geometry)
    cost = pred.cost().reshape(len(variants), n_cand)
    caught = pred.caught.reshape(len(variants), n_cand)
    accel = np.abs(np.diff(paths, 2, axis=1) / DT**2).max(axis=(1, 2)).reshape(len(variants), n_cand)
    reach = workspace.violation(paths).reshape(len(variants), n_cand)
    penalty = 0.001 * np.maximum(accel - workspace.max_acceleration, 0) + 2.0 * reach
    total = (cost + penalty).mean(axis=0)
    rate = caught[1:].mean(axis=0) if perturb is not None else caught[0].astype(float)
    return total, rate


def _cma(x0, sigma0, lo, hi, popsize, generations, seed, score, stop_below=None):
    """Bounded CMA-ES in the unit box; returns (best cost, best vector, evaluations, generations run)."""
    span = hi - lo
    es = cma.CMAEvolutionStrategy(np.clip((x0 - lo) / span, 0, 1), sigma0, cma_options(
        seed, popsize=popsize, bounds=[0, 1], verbose=-9, maxiter=generations))
    best_cost, best_x, n_eval, gen = np.inf, np.asarray(x0, float), 0, 0
    for gen in range(1, generations + 1):
        xs = np.array(es.ask())
        cost, best_cost, best_x, n = score(lo + xs * span, best_cost, best_x)
        n_eval += n
        es.tell(list(xs), list(cost))
        if es.stop() or (stop_below is not None and best_cost < stop_below):
            break
    return best_cost, best_x, n_eval, gen


def search_nominal(label: int, start: styles.StyleParams, *,
                   geometry: ballistics.CupBallGeometry = ballistics.CupBallGeometry(),
                   workspace: Workspace = Workspace(), generations: int = 40, popsize: int = 16,
                   n_perturb: int = 6, timing_cv: float = 0.02, scatter: float = 0.01,
                   random_state: int | np.random.Generator | np.random.SeedSequence | None = 0,
                   explore_restarts: int = 3) -> tuple[styles.StyleParams, dict]:
    """Finds a robust nominal for one style with CMA-ES on the forward model, in two stages.

    1. Explore: a wide search (σ0 = 0.25 of the box, population 24, ``generations`` generations, up to
       ``explore_restarts`` restarts) for any candidate whose own rollout catches.
    2. Robustify: a narrow search (σ0 = 0.08) from the best found, each candidate scored on itself and on
       ``n_perturb`` perturbed copies (timing CV ``timing_cv``, via-point scatter ``scatter`` m), the copies
       redrawn every generation and the incumbent rescored on them.

    Args:
        label: style 0..8.
        start: the initial nominal (e.g. Appendix A's projected into the workspace), also the box centre.
        geometry: cup, string and ball sizes.
        workspace: reach shell and acceleration cap.
        generations: CMA-ES generations per stage, default 40.
        popsize: population of the robust stage, default 16.
        n_perturb: perturbed copies per candidate, default 6.
        timing_cv: relative timing noise of the copies, default 0.02.
        scatter: via-point scatter of the copies (m), default 0.01.
        random_state: seed, SeedSequence or generator.
        explore_restarts: restarts of the exploring stage until a catch is found, default 3.

    Returns:
        (nominal, info) with ``info`` holding the final robust cost and catch rate (on 32 fresh copies), and
        the evaluations used.
    """
    rng = np.random.default_rng(random_state)
    lo, hi = style_bounds(label, start)
    n_via = start.n_via

    def plain(vecs, best_cost, best_x):
        cost, _ = robust_cost(vecs, start.rest, geometry, workspace)
        i = int(np.argmin(cost))
        if cost[i] < best_cost:
            best_cost, best_x = cost[i], vecs[i]
        return cost, best_cost, best_x, len(vecs)

    best_cost, best_x, n_eval = np.inf, start.to_vector(), 0
    for _ in range(explore_restarts):
        c, x, n, _ = _cma(best_x if np.isfinite(best_cost) else start.to_vector(), 0.25, lo, hi, 24,
                          generations, int(rng.integers(1, 2**31 - 1)), plain, stop_below=-0.025)
        n_eval += n
        if c < best_cost:
            best_cost, best_x = c, x
        if best_cost < 0:
            break

    def robust(vecs, best_cost, best_x):
        cand = np.vstack([vecs, best_x])
        copies, _ = robust_cost(cand, start.rest, geometry, workspace,
                                _perturbations(rng, n_perturb, n_via, timing_cv, scatter))
        own, _ = robust_cost(cand, start.rest, geometry, workspace)
        # robust_cost averages the candidate with its copies; weigh the candidate's own rollout up to half.
        cost = 0.5 * own + 0.5 * copies
        # The incumbent is rescored on this generation's copies: a fair comparison, no lucky survivor.
        i = int(np.argmin(cost))
        return cost[:-1], cost[i], cand[i], len(cand) * (n_perturb + 1)

    explored_x = best_x
    _, best_x, n, gens = _cma(best_x, 0.08, lo, hi, popsize, generations, int(rng.integers(1, 2**31 - 1)),
                              robust)
    n_eval += n
    _, own = robust_cost(best_x[None], start.rest, geometry, workspace)
    if own[0] == 0 and best_cost < 0:
        best_x = explored_x  # the robust stage drifted off a catching nominal: keep the one that catches
    final_cost, final_rate = robust_cost(best_x[None], start.rest, geometry, workspace,
                                         _perturbations(np.random.default_rng(12345), 32, n_via,
                                                        timing_cv, scatter))
    nominal = styles.StyleParams.from_vector(best_x, rest=start.rest)
    _, own_rate = robust_cost(best_x[None], start.rest, geometry, workspace)
    return nominal, {"cost": float(final_cost[0]), "robust_catch_rate": float(final_rate[0]),
                     "catches_unperturbed": bool(own_rate[0] > 0), "evaluations": n_eval}


def _search_style(args):
    label, generations, seed, workspace, drake_generations = args
    start = workspace.project(styles.appendix_a_nominal(label))
    nominal, info = search_nominal(label, start, workspace=workspace, generations=generations,
                                   geometry=ballistics.SIM_GEOMETRY,
                                   random_state=np.random.SeedSequence([seed, label]))
    info["drake_before_refinement"] = check_in_drake(nominal)
    if drake_generations > 0:
        nominal, info["drake_refinement"] = refine_in_drake(label, nominal, generations=drake_generations,
                                                            random_state=np.random.SeedSequence([seed, label, 1]))
    info["drake"] = check_in_drake(nominal)
    return label, nominal, info


def check_in_drake(nominal: styles.StyleParams) -> dict:
    """Executes a nominal (no variability, no noise) in the Drake world without correction.

    Returns:
        ``{"ik_feasible", "caught", "min_ball_cup_distance"}``; a plan that ``simulate_episode`` refuses (past the
        joint limits, too fast) is infeasible, not caught, at a distance of 10 m (finite, for CMA-ES).
    """
    from balero import sim
    from balero.demos import generate, variability

    quiet = variability.VariabilityModel(motor_noise=0.0)
    intent = variability.Intent(params=nominal, start_offset=np.zeros(3), posture_offset=np.zeros(7),
                                noise_seed=0, tempo=1.0, gains=np.ones(3))
    from balero.sim.reference_checks import ImplausibleReferenceError

    plan, _, _ = generate.plan_commanded(nominal, intent, quiet)
    try:
        result = sim.simulate_episode((plan.times, plan.q), correction=False)
    except ImplausibleReferenceError:  # past the joint limits or too fast for the arm: not executable, a miss
        return {"ik_feasible": False, "caught": False, "min_ball_cup_distance": 10.0}
    return {"ik_feasible": bool(plan.feasible()), "caught": bool(result.caught),
            "min_ball_cup_distance": float(result.min_ball_cup_distance)}


def drake_cost(params: styles.StyleParams, copies: list[styles.StyleParams]) -> tuple[float, float]:
    """Scores a nominal in the Drake world: the mean over it and its perturbed ``copies`` of -1 per catch, else
    the closest ball-cup distance (m, >= 0). Returns (cost, catch rate)."""
    outcomes = [check_in_drake(p) for p in [params, *copies]]
    scores = [-1.0 if o["caught"] and o["ik_feasible"] else o["min_ball_cup_distance"] + (0 if o["ik_feasible"]
                                                                                          else 1.0)
              for o in outcomes]
    return float(np.mean(scores)), float(np.mean([o["caught"] for o in outcomes]))


def refine_in_drake(label: int, start: styles.StyleParams, *, generations: int = 8, popsize: int = 8,
                    sigma0: float = 0.05, n_perturb: int = 2, timing_cv: float = 0.02, scatter: float = 0.01,
                    random_state=0) -> tuple[styles.StyleParams, dict]:
    """CMA-ES on the Drake world's catch outcome, from `start` (e.g. the forward model's nominal).

    Each candidate is executed with ``n_perturb`` perturbed copies (timing CV ``timing_cv``, via-point scatter
    ``scatter`` m, redrawn every generation) and scored by :func:`drake_cost`; the incumbent is rescored on each
    generation's copies. The search box is ``style_bounds(label, start)``; σ0 is a fraction of it.

    Returns:
        (nominal, info) with the Drake ``cost`` and ``catch_rate`` of the nominal over 4 fresh copies and itself,
        ``episodes`` run, and ``improved`` (whether the nominal differs from `start`).
    """
    rng = np.random.default_rng(random_state)
    lo, hi = style_bounds(label, start)
    n_via = start.n_via
    episodes = 0

    def copies_of(vec, scale, shift):
        v = vec.reshape(n_via, 4).copy()
        out = []
        for s, d in zip(scale, shift):
            w = v.copy()
            w[:, 0] *= s
            w[:, 1:] += d
            out.append(styles.StyleParams.from_vector(w.reshape(-1), rest=start.rest))
        return out

    def score(vecs, best_cost, best_x):
        nonlocal episodes
        scale, shift = _perturbations(rng, n_perturb, n_via, timing_cv, scatter)
        cand = np.vstack([vecs, best_x])
        costs = np.array([drake_cost(styles.StyleParams.from_vector(v, rest=start.rest),
                                     copies_of(v, scale, shift))[0] for v in cand])
        episodes += len(cand) * (n_perturb + 1)
        i = int(np.argmin(costs))
        return costs[:-1], costs[i], cand[i], len(cand)

    x0 = start.to_vector()
    _, best_x, _, gens = _cma(x0, sigma0, lo, hi, popsize, generations, int(rng.integers(1, 2**31 - 1)), score)
    nominal = styles.StyleParams.from_vector(best_x, rest=start.rest)
    check = np.random.default_rng(12345)
    cost, rate = drake_cost(nominal, copies_of(best_x, *_perturbations(check, 4, n_via, timing_cv, scatter)))
    return nominal, {"drake_cost": cost, "drake_catch_rate": rate, "episodes": episodes + 5,
                     "generations": gens, "improved": bool(not np.allclose(best_x, x0))}


def search_all(labels, *, generations: int = 60, seed: int = 0, jobs: int = 1, progress: bool = True,
               workspace: Workspace = Workspace(),
               drake_generations: int = 8) -> tuple[dict[int, styles.StyleParams], dict]:
    """Searches the nominals of several styles (in parallel over styles), refining each in Drake.

    Each style starts from the Appendix A nominal (docs/physics.md §4) projected into the arm's workspace
    (:meth:`Workspace.project`); see :func:`search_nominal` for the forward-model stages and
    :func:`refine_in_drake` for the last, in the Drake world (``drake_generations`` generations; 0 skips it).

    Returns:
        (label -> nominal, info with per-style ``scores``: forward-model cost, robust catch rate, evaluations,
        and the Drake check).
    """
    from balero.parallel import imap

    tasks = [(int(k), generations, seed, workspace, drake_generations) for k in labels]
    out = {}
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(tasks), desc="nominals", unit="style")
    try:
        for _, (label, nominal, info) in imap(_search_style, tasks, jobs):  # as each style finishes
            out[label] = (nominal, info)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    info = {"source": (f"balero.demos.search.search_all: CMA-ES on the forward model from Appendix A projected into "
                       f"the workspace; explore (sigma 0.25, popsize 24) then robustify (sigma 0.08, popsize 16, "
                       f"6 perturbed copies: 2 % timing, 1 cm), {generations} generations each; then CMA-ES in the "
                       f"Drake world (sigma 0.05, popsize 8, 2 perturbed copies), {drake_generations} generations; "
                       f"seed {seed}"),
            "scores": {str(k): v[1] for k, v in sorted(out.items())}}
    return {k: v[0] for k, v in out.items()}, info


def merge_searched(old: dict, old_info: dict, new: dict, new_info: dict) -> tuple[dict, dict]:
    """Puts the nominals of a partial search (some styles) into a full set, keeping each style's provenance.

    The merged ``info["source"]`` stays that of the styles not searched again, and ``info["sources"]`` names,
    per searched style label, the search that made it (a later search of the same style replaces it), so a
    partial run never claims the other styles were made its way.

    Args:
        old, old_info: the full set and its info (``load_nominals``).
        new, new_info: the searched styles and their info (``search_all``).

    Returns:
        (label -> StyleParams, info).
    """
    nominals = {**old, **new}
    info = {**old_info}
    info["scores"] = {**old_info.get("scores", {}), **new_info.get("scores", {})}
    info["sources"] = {**old_info.get("sources", {}), **{str(k): new_info["source"] for k in sorted(new)}}
    return nominals, info
