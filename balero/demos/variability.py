"""The human side of a demonstration: how one performance of a style differs from its nominal.

Following ``docs/physics.md`` §5, a trial's *intent* is drawn around the style's nominal:

* tempo: a global time scale ~ N(1, ``tempo_cv``^2) times a log-normal per-segment jitter (σ ``segment_jitter``);
  the rest before the movement varies by ``rest_cv``;
* amplitude: a per-axis gain ~ N(1, ``amplitude_cv``^2) on every via-point offset;
* via-point scatter: N(0, ``scatter``^2) per coordinate (m);
* posture: the start position of the cup (N(0, ``start_scatter``^2) per axis, m) and the relaxed posture that
  the inverse kinematics is pulled to (elbow swivel via humeral rotation and abduction, and the wrist,
  N(0, ``posture_sd``^2) rad);
* signal-dependent motor noise (Harris & Wolpert 1998): cup velocity noise with SD ``motor_noise`` times the
  planned speed, low-pass filtered at ``motor_noise_cutoff`` Hz and integrated. (Velocity-level rather than the
  acceleration-level noise: integrated twice, acceleration noise leaves a velocity drift after the
  movement; velocity noise leaves only a small final offset, like a person's.)

The *catch* is then re-planned (:func:`replan_catch`): seeing the ball, the presenter moves the catching
via-point (and its timing) so that the forward model predicts a catch, with a warm-started CMA-ES.
"""

from __future__ import annotations

import dataclasses

import cma
import numpy as np
from scipy.signal import butter, sosfiltfilt

from balero.cma_seeding import cma_options
from balero import ballistics
from balero.ballistics import DT
from balero.demos import styles


@dataclasses.dataclass(frozen=True)
class VariabilityModel:
    """Sizes of the human variability (defaults: docs/physics.md §5)."""

    tempo_cv: float = 0.05
    segment_jitter: float = 0.04
    rest_cv: float = 0.2
    amplitude_cv: float = 0.10
    scatter: float = 0.015
    start_scatter: float = 0.015
    posture_sd: float = 0.10
    motor_noise: float = 0.05
    motor_noise_cutoff: float = 6.0


@dataclasses.dataclass
class Intent:
    """One trial's plan before the catch is re-planned.

    Attributes:
        params: the varied via-points.
        start_offset: (3,) cup start position relative to the default start (m).
        posture_offset: (7,) offset of the relaxed posture for the inverse kinematics (rad).
        noise_seed: seed of the motor-noise realisation.
        tempo: the global time scale drawn.
        gains: (3,) the per-axis amplitude gains drawn.
    """

    params: styles.StyleParams
    start_offset: np.ndarray
    posture_offset: np.ndarray
    noise_seed: int
    tempo: float
    gains: np.ndarray


def sample_intent(nominal: styles.StyleParams, rng: np.random.Generator,
                  model: VariabilityModel = VariabilityModel()) -> Intent:
    """Draws one performance's intent around `nominal`.

    Args:
        nominal: the style's nominal via-points.
        rng: the random generator (the only source of randomness).
        model: variability sizes.

    Returns:
        The intent.
    """
    tempo = float(np.clip(1.0 + model.tempo_cv * rng.standard_normal(), 0.85, 1.15))
    jitter = np.exp(model.segment_jitter * rng.standard_normal(nominal.n_via))
    durations = nominal.durations * tempo * jitter
    rest = float(np.clip(nominal.rest * (1.0 + model.rest_cv * rng.standard_normal()), 0.12, 0.5))
    gains = np.clip(1.0 + model.amplitude_cv * rng.standard_normal(3), 0.75, 1.25)
    offsets = nominal.offsets * gains + model.scatter * rng.standard_normal(nominal.offsets.shape)
    start = model.start_scatter * rng.standard_normal(3)
    posture = np.zeros(7)
    # Elbow swivel (humeral rotation with a little abduction) and the wrist: the task-irrelevant directions.
    posture[[1, 2, 4, 5, 6]] = model.posture_sd * rng.standard_normal(5) * np.array([0.5, 1.0, 1.0, 0.7, 0.5])
    return Intent(params=styles.StyleParams(durations=durations, offsets=offsets, rest=rest),
                  start_offset=start, posture_offset=posture, noise_seed=int(rng.integers(2**31 - 1)),
                  tempo=tempo, gains=gains)


NOISE_HORIZON = 6.0
"""Length of the canonical motor-noise realisation (s of movement time): longer than any movement."""
NOISE_STEP = 1e-3


def motor_noise(params: styles.StyleParams, times: np.ndarray, seed: int,
                model: VariabilityModel = VariabilityModel()) -> np.ndarray:
    """Signal-dependent displacement noise of a planned cup path.

    The white noise is drawn on one canonical grid (``NOISE_STEP`` over ``NOISE_HORIZON``, from movement time
    0), so one seed is one realisation whatever times it is evaluated at: the re-planned path of a trial meets
    the same noise as its intent, and the executed path the same noise that the re-planning saw.

    Args:
        params: the planned via-points.
        times: (S,) movement times (s; negative before the movement).
        seed: seed of the realisation.
        model: variability sizes.

    Returns:
        (S, 3) displacement noise (m): zero before the movement, constant after it.
    """
    rng = np.random.default_rng(seed)
    grid = np.arange(0.0, NOISE_HORIZON, NOISE_STEP)
    path = styles.sample_path(params, grid)
    speed = np.linalg.norm(np.gradient(path, NOISE_STEP, axis=0), axis=1)
    sos = butter(2, model.motor_noise_cutoff, fs=1.0 / NOISE_STEP, output="sos")
    # Unit-variance low-passed noise, scaled by the planned speed: SD of the velocity error = k |v|.
    smooth = sosfiltfilt(sos, rng.standard_normal((grid.size, 3)), axis=0)
    smooth /= smooth.std(axis=0)
    displacement = np.cumsum(model.motor_noise * speed[:, None] * smooth, axis=0) * NOISE_STEP
    t = np.clip(np.asarray(times, dtype=float), 0.0, grid[-1])
    return np.stack([np.interp(t, grid, displacement[:, i]) for i in range(3)], axis=1)


def noisy_path(params: styles.StyleParams, times: np.ndarray, noise_seed: int,
               model: VariabilityModel = VariabilityModel()) -> np.ndarray:
    """The cup offsets (S, 3) in m that the presenter executes at movement `times` (s): plan plus motor noise."""
    return styles.sample_path(params, times) + motor_noise(params, times, noise_seed, model)


def replan_catch(intent: Intent, *, geometry: ballistics.CupBallGeometry = ballistics.CupBallGeometry(),
                 workspace: styles.Workspace = styles.Workspace(), model: VariabilityModel = VariabilityModel(),
                 n_replanned: int = 1, sigma: float = 0.05, popsize: int = 8, generations: int = 15,
                 rng: np.random.Generator | None = None, horizon: float = 0.8,
                 execution_error=None, centring: float = 0.008,
                 n_alternatives: int = 4) -> tuple[styles.StyleParams, dict]:
    """Re-plans the last via-point(s) of a trial so the forward model predicts a catch.

    The presenter keeps the first part of the movement and moves the catch (its position and when it is
    reached) with a warm-started CMA-ES, under the trial's own motor-noise realisation. If the intent already
    catches with margin, it is returned unchanged.

    Args:
        intent: the trial's intent.
        geometry: cup, string and ball sizes for the forward model.
        workspace: reach shell and acceleration cap.
        model: variability sizes (for the motor noise).
        n_replanned: how many via-points from the end are re-planned (1: the catch; 2: also the last swing).
        sigma: CMA-ES step size for positions (m); durations move by ``sigma`` s * 2.
        popsize: CMA-ES population, default 8.
        generations: at most this many generations, default 15.
        rng: generator for CMA-ES's seed.
        horizon: time followed after the settle knot (s).
        execution_error: optional callable(times (S,) movement time s) -> (S, 3) m: how the executed cup
            path was seen to deviate from the plan in an earlier execution (inverse kinematics and tracking);
            the forward model then predicts plan + error, like a person correcting for their own bias.
        centring: a re-planned catch must bring the ball into the cup within this distance of its axis (m),
            default 0.008: the search stops early only for such a catch.
        n_alternatives: at most this many distinct predicted catches are returned, best first, default 4.

    Returns:
        (params, info) where params is the best re-planned trial and info has ``predicted_catch`` (bool),
        ``alternatives`` (up to `n_alternatives` distinct predicted catches, best first, as StyleParams),
        ``costs`` (their forward-model costs), ``rollouts`` (forward-model evaluations) and ``generations``.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    base = intent.params.to_vector().reshape(-1, 4)
    n_via = base.shape[0]
    k = min(n_replanned, n_via)
    free = base[n_via - k:].copy()

    def evaluate(free_vectors: np.ndarray) -> tuple[np.ndarray, ballistics.Prediction]:
        cands = np.repeat(base[None], len(free_vectors), axis=0)
        cands[:, n_via - k:] = free_vectors.reshape(-1, k, 4)
        cands[:, :, 0] = np.maximum(cands[:, :, 0], 0.06)
        t_end = intent.params.rest + cands[:, :, 0].sum(1).max() + styles.SETTLE_TIME + horizon
        times = np.arange(0.0, t_end, DT)
        paths = np.stack([noisy_path(styles.StyleParams.from_vector(c, intent.params.rest), times,
                                     intent.noise_seed, model) for c in cands])
        if execution_error is not None:
            paths = paths + execution_error(times)[None]
        pred = ballistics.predict(paths, DT, geometry)
        accel = np.abs(np.diff(paths, 2, axis=1) / DT**2).max(axis=(1, 2))
        penalty = 0.001 * np.maximum(accel - workspace.max_acceleration, 0) + 2.0 * workspace.violation(paths)
        return pred.cost() + penalty, pred

    def to_params(free_vector):
        v = base.copy()
        v[n_via - k:] = free_vector.reshape(k, 4)
        v[:, 0] = np.maximum(v[:, 0], 0.06)
        return styles.StyleParams.from_vector(v.reshape(-1), intent.params.rest)

    def finish(rollouts, gens):
        # Every distinct predicted catch, best first: the caller tries them in the world in that order (a
        # person who sees the first correction fail tries the next best one).
        catches.sort(key=lambda c: c[0])
        kept = []
        for c, x in catches:
            if all(np.linalg.norm(x - y) > 0.005 for _, y in kept):
                kept.append((c, x))
            if len(kept) == n_alternatives:
                break
        best = kept[0][1] if kept else best_x
        return to_params(best), {"predicted_catch": bool(kept), "rollouts": rollouts, "generations": gens,
                                 "alternatives": [to_params(x) for _, x in kept],
                                 "costs": [float(c) for c, _ in kept]}

    catches = []
    cost0, pred0 = evaluate(free.reshape(1, -1))
    # Forward-model cost of a catch is entry offset - clearance - 0.02 (see Prediction.cost): a catch whose
    # ball enters within ``centring`` of the cup axis has the margin to survive the model's few-mm errors.
    good_enough = -0.02 - (pred0.clearance - centring)
    best_cost, best_x, rollouts = cost0[0], free.reshape(-1), 1
    if pred0.caught[0]:
        catches.append((cost0[0], free.reshape(-1)))
    if cost0[0] < good_enough:
        return finish(1, 0)
    # The catch moves most; an earlier re-planned via-point (the last swing or jerk) moves half as much.
    scale = np.concatenate([np.array([2.0 * sigma, sigma, sigma, sigma]) * (1.0 if i == k - 1 else 0.5)
                            for i in range(k)])
    es = cma.CMAEvolutionStrategy(np.zeros(4 * k), 1.0, cma_options(
        int(rng.integers(1, 2**31 - 1)), popsize=popsize, verbose=-9, CMA_stds=scale, maxiter=generations))
    gen = 0
    for gen in range(1, generations + 1):
        steps = np.array(es.ask())
        xs = free.reshape(-1) + steps
        cost, pred = evaluate(xs)
        rollouts += len(xs)
        es.tell(list(steps), list(cost))
        catches.extend((c, x) for c, x, ok in zip(cost, xs, pred.caught) if ok and c < -0.02)
        i = int(np.argmin(cost))
        if cost[i] < best_cost:
            best_cost, best_x = cost[i], xs[i]
        # Stop once a predicted catch is well centred: a person stops correcting then.
        if best_cost < good_enough:
            break
    return finish(rollouts, gen)
