"""Template movements conditioned on a predicted catch: the template as a prior, an internal model as the judge.

A template sampled the paper's way (docs/math.md §10: h_1 and the noise drawn from their distributions) is an
open-loop movement, and Balero forgives only centimetres: balero's templates sampled that way almost never
catch (the study reports it). A person does not play open loop either; the presenter re-plans its catch with
an internal forward model of the ball (``balero.ballistics``). This module does the same with a
template: it searches, among the template's own movements, for one that the internal model predicts to
catch, staying close to the template's prior.

How (a departure from the paper, which samples only):

1. Draw the state noise eta^h_{2:T} and a start eps_0 ~ N(0, I) of the whitened initial state eps,
   h_1 = m_1 + sqrt(var_1) * eps, exactly as the paper's sampling does (``eps``, not ``z``: z is the paper's
   template indicator).
2. With the noise fixed, the movement is linear in eps: X(eps) = X_0 + sum_j eps_j G_j (each G_j is the template's
   response to a unit of the j-th initial-state direction), and so is the smoothing spline that
   ``balero.sim.TemplateSource`` fits to it. Candidate movements therefore cost one small matrix product, the
   arm's forward kinematics (``balero.sim.kinematics``) and the ball forward model, batched over a population.
3. CMA-ES (the ``cma`` package) minimises ``forward-model cost + prior_weight * |eps|^2 / 2`` over eps: the
   forward model's near-continuous miss distance (negative for a catch, lower when better centred) plus the
   negative log prior of h_1 in metres per nat. It stops early once a well-centred catch is predicted, and
   restarts from a fresh draw (new eps_0 and noise) if no catch is predicted. Later attempts draw the state noise
   at a smaller scale (``noise_scales``, default full, full, half): in a long pumping swing the drawn noise
   alone can scatter the ball more than any initial state within the prior can make up for, and shrinking it
   moves toward the noise's prior mode rather than away from the template.

The observation noise eta^v is left out (the model's account of measurement noise, not of the movement), as for
``observation_noise=False`` in ``BayesianLGSSMMixture.sample``. The result is a mode of
p(h_1 | template, noise draw) p(catch predicted | movement): a movement the template finds plausible
(``eps_norm`` is reported; |eps| of a prior draw is about sqrt(H)), not a new movement outside it. The Drake world
still decides whether it catches.
"""

from __future__ import annotations

import dataclasses
import functools

import cma
import numpy as np

from balero.cma_seeding import cma_options
from balero import ballistics
from balero.arm import POSITION_LOWER_LIMITS, POSITION_UPPER_LIMITS
from balero.learn.generation import rollout
from balero.sim.kinematics import cup_poses
from balero.sim.reference_checks import LIMIT_MARGIN
from balero.sim.template_source import smooth_joint_trajectory



@dataclasses.dataclass(frozen=True)
class ConditioningConfig:
    """Settings of the catch-conditioned search.

    Attributes:
        popsize: CMA-ES population per generation. Default 32 (a batch of 32 costs ~1.4x one of 16).
        max_generations: generations per attempt. Default 25.
        noise_scales: one attempt per entry, each a fresh draw of eps_0 and of the state noise at this scale of
            its standard deviation, tried in turn until a catch is predicted. Default (1.0, 1.0, 0.5).
        sigma0: CMA-ES initial step in whitened units. Default 0.5.
        prior_weight: metres of forward-model cost per nat of prior, i.e. how strongly the search stays near
            the template's typical initial states. Default 0.002 (|eps| grows by about 1 over 20 cm of miss).
        prediction_step: the forward model's integration step (s). Default 1e-3, the Drake world's step. At
            2 ms the search is about twice as fast, but in a side run on a ``balero run --quick`` library (3
            draws per template, population 16, 40 generations) fewer of its predicted catches held in Drake:
            21 of 27, against 24 of 28 at 1 ms.
        centring: the search stops once a catch is predicted with the ball entering within this fraction of the
            clearance (cup inner radius - ball radius - entry margin) of the cup axis. Default 0.5.
        max_tilt: a predicted catch with the cup tilted more than this at entry (rad) counts as a near miss,
            since the forward model assumes an upright cup. Default 0.25.
        state_noise: draw the state noise eta^h as the paper does (True), or propagate h_1 noise-free. Default
            True.
        component_draws: for a template of several components (:class:`TemplateCatchSampler`), how many times in
            all a movement's component may be drawn: after a search that predicts no catch, the component is drawn
            again by weight and searched afresh. Conditioning on the catch conditions the component as well,
            p(c | catch) proportional to w_c P(catch | c), which rejecting the failed searches samples (capped
            here; after the last draw the nearest miss found is kept). 1 draws once. Default 3.
        geometry: the forward model's sizes; default those of balero.sim's world.
    """

    popsize: int = 32
    max_generations: int = 25
    noise_scales: tuple[float, ...] = (1.0, 1.0, 0.5)
    sigma0: float = 0.5
    prior_weight: float = 0.002
    prediction_step: float = 1e-3
    centring: float = 0.5
    max_tilt: float = 0.25
    state_noise: bool = True
    component_draws: int = 3
    geometry: ballistics.CupBallGeometry | None = None

    def __post_init__(self):
        for name in ("popsize", "max_generations", "component_draws"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        scales = tuple(float(x) for x in np.atleast_1d(self.noise_scales))
        if not scales or not all(0.0 <= x <= 1.0 for x in scales):
            raise ValueError(f"noise_scales must be one or more values in [0, 1], got {self.noise_scales}")
        object.__setattr__(self, "noise_scales", scales)
        for name in ("sigma0", "max_tilt", "prediction_step", "centring"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.prior_weight >= 0:
            raise ValueError(f"prior_weight must be >= 0, got {self.prior_weight}")


@dataclasses.dataclass
class ConditionedMovement:
    """One catch-conditioned movement and how it was found.

    Attributes:
        movement: (T, V) joint angles and velocities in recorded units (rad, rad/s).
        predicted_catch: whether the forward model predicts a catch (False: the best near miss found).
        predicted_entry_time: seconds from the movement's start (NaN without a predicted catch).
        predicted_miss_distance: forward-model miss distance (m), 0 for a predicted catch; NaN when the best
            movement found puts the ball into a cup tilted beyond ``max_tilt`` (no distance measures that miss).
        eps_norm: |eps| of the initial state found, in whitened prior units (a prior draw has about sqrt(H)).
        eps0_norm: |eps_0| of the draw the search started from.
        attempts: fresh draws used.
        noise_scale: the state-noise scale of the draw that was kept.
        rollouts: forward-model rollouts evaluated.
        base: (T, V) X_0, the movement for eps = 0 with the kept draw's state noise: ``movement = base +
            sum_j eps_j G_j`` (what a re-planner, ``balero.replanning``, changes eps of).
        eps: (H,) the whitened initial state found.
        component: the model component searched (set by :class:`TemplateCatchSampler`; None from a
            :class:`CatchConditionedSampler` alone).
        component_draws: how many components :class:`TemplateCatchSampler` drew for this movement
            (``ConditioningConfig.component_draws``); ``attempts`` and ``rollouts`` count all of their searches.
    """

    movement: np.ndarray
    predicted_catch: bool
    predicted_entry_time: float
    predicted_miss_distance: float
    eps_norm: float
    eps0_norm: float
    attempts: int
    rollouts: int
    noise_scale: float
    base: np.ndarray | None = None
    eps: np.ndarray | None = None
    component: int | None = None
    component_draws: int = 1


def _limit_excess(Q: np.ndarray) -> np.ndarray:
    """(P,) largest excursion (rad) of angle paths Q (P, T, 7) beyond what ``balero.sim`` accepts of a reference."""
    below = (POSITION_LOWER_LIMITS - LIMIT_MARGIN) - Q
    above = Q - (POSITION_UPPER_LIMITS + LIMIT_MARGIN)
    return np.maximum(np.maximum(below, above).max(axis=(1, 2)), 0.0)


class CatchConditionedSampler:
    """Searches a template's movements for ones predicted to catch (see the module docstring).

    Args:
        model: a fitted ``balero.learn.BayesianLGSSMMixture`` (or a ``TemplateLibrary``'s ``model``) whose
            observations are balero's 7 joint angles then 7 velocities.
        component: one of the model's components (:class:`TemplateCatchSampler` searches a template).
        sample_rate: the template's frame rate (Hz). Default 200.
        config: the search settings.
        n_timesteps: the frames the movement is played over (default the component's ``n_timesteps_``).
    """

    def __init__(self, model, component: int, *, sample_rate: float = 200.0,
                 config: ConditioningConfig = ConditioningConfig(), n_timesteps: int | None = None):
        self._smooth = smooth_joint_trajectory
        self.params = model.generative_parameters(component, n_timesteps)
        if self.params["B"].shape[0] != 14:
            raise ValueError(f"catch conditioning needs 14 observations (7 angles, 7 velocities), the model has "
                             f"{self.params['B'].shape[0]}")
        if not sample_rate > 0:
            raise ValueError(f"sample_rate must be > 0, got {sample_rate}")
        self.config = config
        self.geometry = config.geometry or ballistics.SIM_GEOMETRY
        self.sample_rate = float(sample_rate)
        self.n_timesteps = int(model.n_timesteps_[component] if n_timesteps is None else n_timesteps)
        self.times = np.arange(self.n_timesteps) / self.sample_rate
        p = self.params
        H = p["A"].shape[0]
        # A phase-indexed template (docs/math.md §15) rolls out over its phase frames and is played back in time by
        # the linear map time_map (n_timesteps, phase frames); a time-indexed one rolls out over n_timesteps.
        self._time_map = p.get("time_map")
        self._steps = self.n_timesteps if self._time_map is None else self._time_map.shape[1]
        # Response of the movement (recorded units, without the mean) to each whitened initial-state direction.
        G = self._in_time(rollout(p["A"], p["B"], None, np.diag(np.sqrt(p["var_1"])), self._steps))  # (T, V, H)
        self.G = np.moveaxis(G, 2, 0) * p["scale"]                                                 # (H, T, V)
        # The smoothing spline is linear in its data: smooth each direction once. Its angles are evaluated at
        # the frame times; the cup path in between is interpolated linearly (for a cup accelerating at 50 m/s^2
        # the error is a * dt^2 / 8 = 0.16 mm at 200 Hz), which saves the kinematics 5-10x.
        self.QG = np.stack([self._smoothed_angles(g) for g in self.G])                            # (H, T, 7)
        self.hidden_dim = H
        # The interpolation grid of the prediction steps, computed once (it is the same for every candidate).
        u = np.arange(0.0, self.times[-1], config.prediction_step) * self.sample_rate
        self._grid_index = np.minimum(u.astype(int), self.n_timesteps - 2)
        self._grid_weight = (u - self._grid_index)[None, :, None]

    def _in_time(self, X: np.ndarray) -> np.ndarray:
        """A rollout over the template's own index (its first axis) as frames in time."""
        return X if self._time_map is None else np.tensordot(self._time_map, X, axes=(1, 0))

    def _smoothed_angles(self, X: np.ndarray) -> np.ndarray:
        return self._smooth(self.times, X).vector_values(self.times).T

    def _fine(self, values: np.ndarray) -> np.ndarray:
        """(P, T, d) frame-time values linearly interpolated to the prediction steps (P, S, d)."""
        i, w = self._grid_index, self._grid_weight
        return values[:, i] * (1.0 - w) + values[:, i + 1] * w

    def _base(self, rng: np.random.Generator, noise_scale: float = 1.0) -> np.ndarray:
        """X_0 (T, V): the template's movement from h_1 = m_1 with one draw of the state noise at ``noise_scale``
        of its standard deviation (recorded units)."""
        p = self.params
        noise = None
        if self.config.state_noise:
            noise = noise_scale * np.sqrt(p["var_H"]) * rng.standard_normal((self._steps, self.hidden_dim))
        return self._in_time(rollout(p["A"], p["B"], p["mu"], p["m1"], self._steps, noise)) * p["scale"] + p["mean"]

    def _evaluate(self, batches: list[tuple]) -> list[tuple]:
        """Scores candidate batches [(Q0 (T, 7), E (P_i, H)[, A0 (T, 7)]), ...] of one or more searches in one
        forward-model run. Q0 are the smoothed angles of the base movement X_0; A0, when given, its raw angles,
        which ``balero.sim`` checks against the joint limits too (``check_reference_samples``).

        Every candidate is computed exactly as it would be alone (its own tensordot; the kinematics and the
        forward model treat paths independently), so searching together changes no result, only the time: a
        forward-model step for 160 paths costs about 2.3x one for 32 (``benchmarks/bench_ballistics.py``).

        Returns:
            per batch, (cost (P_i,), predicted catch (P_i,), the forward model's Prediction of those paths).
        """
        Q = np.concatenate([batch[0][None] + np.tensordot(batch[1], self.QG, axes=1) for batch in batches])
        position, axis = cup_poses(Q)
        pred = ballistics.predict(self._fine(position), self.config.prediction_step, self.geometry)
        cost = pred.cost()
        frame = np.clip(np.rint(np.nan_to_num(pred.entry_time) * self.sample_rate).astype(int), 0, Q.shape[1] - 1)
        tilt = np.arccos(np.clip(axis[np.arange(len(Q)), frame, 2], -1.0, 1.0))
        tilted = pred.caught & (tilt > self.config.max_tilt)
        caught = pred.caught & ~tilted
        cost = np.where(tilted, 0.01 + tilt - self.config.max_tilt, cost)
        # A movement past the joint limits would be refused by simulate_episode: never a catch, and steered back.
        excess = _limit_excess(Q)
        # the samples themselves, noise and all, must pass the door too, not only their smoothing spline
        raw = [_limit_excess(batch[2][None] + np.tensordot(batch[1], self.G[:, :, :7], axes=1)) if len(batch) > 2
               else np.zeros(len(batch[1])) for batch in batches]
        excess = np.maximum(excess, np.concatenate(raw))
        caught &= excess == 0.0
        cost = np.where(excess > 0.0, np.maximum(cost, 0.0) + 1.0 + excess, cost)
        E_all = np.concatenate([batch[1] for batch in batches])
        cost = cost + self.config.prior_weight * 0.5 * np.sum(E_all ** 2, axis=1)
        out, start = [], 0
        for batch in batches:
            sl = slice(start, start + len(batch[1]))
            out.append((cost[sl], caught[sl], pred.select(sl)))
            start = sl.stop
        return out

    def sample(self, random_state=None) -> ConditionedMovement:
        """One catch-conditioned movement; all randomness flows from ``random_state`` (int, None or Generator)."""
        return self.sample_many([random_state])[0]

    def sample_many(self, random_states) -> list[ConditionedMovement]:
        """One catch-conditioned movement per entry of ``random_states``, the searches run side by side.

        Each search draws only from its own generator and gets exactly the scores it would get alone, so
        ``sample_many(seeds)[i]`` equals ``sample(seeds[i])``; the searches' candidates share each forward-model
        run, which is where the time goes.
        """
        searches = [self._search(np.random.default_rng(s)) for s in random_states]
        results: list = [None] * len(searches)
        pending = {i: next(search) for i, search in enumerate(searches)}  # every search scores >= 1 batch
        while pending:
            order = list(pending)
            for i, scored in zip(order, self._evaluate([pending[i] for i in order])):
                try:
                    pending[i] = searches[i].send(scored)
                except StopIteration as done:
                    results[i] = done.value
                    del pending[i]
        return results

    def _search(self, rng: np.random.Generator):
        """One search, as a coroutine: yields candidate batches (Q0, E), is sent their scores (see
        :meth:`_evaluate`), and returns the :class:`ConditionedMovement`."""
        cfg = self.config
        best = None
        rollouts = 0
        for attempt, noise_scale in enumerate(cfg.noise_scales, start=1):
            X0 = self._base(rng, noise_scale)
            Q0 = self._smoothed_angles(X0)
            eps0 = rng.standard_normal(self.hidden_dim)
            es = cma.CMAEvolutionStrategy(eps0, cfg.sigma0, cma_options(
                int(rng.integers(1, 2 ** 31 - 1)), popsize=cfg.popsize, maxiter=cfg.max_generations, verbose=-9))
            attempt_best = None
            while not es.stop():
                E = np.asarray(es.ask())
                cost, caught, pred = yield Q0, E, X0[:, :7]
                rollouts += len(E)
                es.tell(list(E), cost.tolist())
                i = int(np.argmin(cost))
                if attempt_best is None or cost[i] < attempt_best[0]:
                    tilted = bool(pred.caught[i]) and not caught[i]  # entered, but the cup was tilted
                    attempt_best = (float(cost[i]), E[i].copy(), bool(caught[i]), float(pred.entry_time[i]),
                                    float("nan") if tilted else float(pred.min_distance[i]), X0, eps0)
                # Stop once a catch is predicted well inside the clearance: more search buys nothing the
                # Drake world can tell apart.
                if attempt_best[2] and pred.entry_offset[i] <= cfg.centring * pred.clearance:
                    break
            if best is None or (attempt_best[2], -attempt_best[0]) > (best[2], -best[0]):
                best = attempt_best + (attempt, noise_scale)
            if best[2]:
                break
        _, eps, caught, entry, miss, X0, eps0, attempts, noise_scale = best
        movement = X0 + np.einsum("h,htv->tv", eps, self.G)
        return ConditionedMovement(movement=movement, predicted_catch=caught,
                                   predicted_entry_time=entry if caught else float("nan"),
                                   predicted_miss_distance=0.0 if caught else miss,
                                   eps_norm=float(np.linalg.norm(eps)), eps0_norm=float(np.linalg.norm(eps0)),
                                   attempts=attempts, rollouts=rollouts, noise_scale=noise_scale, base=X0,
                                   eps=eps.copy())

    def noise_directions(self, after_frame: int, target_frame: int) -> tuple[np.ndarray, np.ndarray]:
        """The least state noise that moves the joint angles at ``target_frame`` and changes nothing up to
        ``after_frame``: orthonormal whitened noise sequences and the movements they add (docs/conditioning.md §5.8).

        With the noise written eta_s = sqrt(var_H) * z_s (z whitened), the angles at the target frame are linear in
        the z_s of the steps after ``after_frame``, ``q_e = sum_s M_s z_s``, and ``W = sum_s M_s M_s^T`` is the
        covariance the template gives them. The directions ``b_j(s) = M_s^T v_j / sqrt(lambda_j)`` (W's eigenpairs,
        those above 1e-9 of the largest) are orthonormal in z, and a change of ``c`` along them moves q_e by
        ``V diag(sqrt(lambda)) c`` with the least |z change| that does so: the template's cheapest way to put the
        joints elsewhere at that frame.

        Args:
            after_frame: the last frame (index into ``times``) that must not change.
            target_frame: the frame whose angles the directions move (> after_frame).

        Returns:
            (noise (M, steps, H) whitened sequences over the template's own index (row 0 unused, as in
            ``rollout``), movements (M, T, V) in recorded units, without the mean); M = 0 when nothing after
            ``after_frame`` reaches the target frame.
        """
        p = self.params
        A, B, std = p["A"], p["B"], np.sqrt(p["var_H"])
        H, steps = self.hidden_dim, self._steps
        if not 0 <= after_frame < target_frame < self.n_timesteps:
            raise ValueError(f"need 0 <= after_frame < target_frame < {self.n_timesteps}, got {after_frame}, "
                             f"{target_frame}")
        if self._time_map is None:
            weights = np.zeros(steps)
            weights[target_frame] = 1.0
            first = after_frame + 1
        else:  # the frames are interpolated between phase frames: noise after those the fixed frames use
            weights = self._time_map[target_frame]
            first = int(np.flatnonzero(self._time_map[after_frame])[-1]) + 1
        first = max(first, 1)
        last = int(np.flatnonzero(weights)[-1])
        empty = np.zeros((0, steps, H)), np.zeros((0, self.n_timesteps, B.shape[0]))
        if first > last:
            return empty
        # M_s = sum_k w_k C A^(k-s) sqrt(var_H) over the target's steps k >= s, from the powers C A^j kept once
        powers = self._angle_powers                                             # (steps, 7, H)
        s = np.arange(first, last + 1)
        M = np.zeros((len(s), 7, H))
        for k in np.flatnonzero(weights[first:last + 1]) + first:
            M[:k - first + 1] += weights[k] * powers[k - s[:k - first + 1]]
        M *= std
        flat = M.transpose(1, 0, 2).reshape(7, -1)
        lam, V = np.linalg.eigh(flat @ flat.T)
        keep = lam > 1e-9 * lam.max() if lam.max() > 0 else np.zeros(7, bool)
        if not keep.any():
            return empty
        lam, V = lam[keep], V[:, keep]
        noise = np.zeros((len(lam), steps, H))
        noise[:, first:last + 1] = np.matmul((V / np.sqrt(lam)).T, M).transpose(1, 0, 2)
        drive = std[:, None] * noise[:, first:last + 1].transpose(1, 2, 0)        # (n, H, M)
        states = np.empty_like(drive)
        h = np.zeros((H, len(lam)))
        for i in range(len(drive)):
            h = A @ h + drive[i]
            states[i] = h
        X = np.zeros((steps, B.shape[0], len(lam)))
        X[first:last + 1] = B @ states
        # past the last noise step the state runs free: B A^j h_last, from the powers kept once
        X[last + 1:] = self._output_powers[1:steps - last] @ h
        return noise, np.moveaxis(self._in_time(X), 2, 0) * p["scale"]

    _LIMIT_OVERSHOOT = 0.01
    """How far inside its limit (rad) :meth:`within_limits` moves the angle of each step."""

    def within_limits(self, base: np.ndarray, eps: np.ndarray, *, max_steps: int = 60):
        """The movement ``base + sum_j eps_j G_j`` brought inside the arm's joint limits by a least change of its
        whitened initial state and state noise, one violation at a time (docs/conditioning.md §5.9).

        Each step takes the frame and joint furthest outside its limit and moves that angle inside it, by
        ``_LIMIT_OVERSHOOT`` (so that its neighbours, which move less, are not the next step's), by the least whitened change of (eps, noise) that does so: the angle is linear in both, with the
        gradient ``G_j`` in eps and, in the noise, one whose norm :meth:`noise_directions` gives (orthonormal
        directions, so the least change along them is the least change of the noise). Other frames move with it, as
        the template's dynamics carry the change.

        Args:
            base: (T, V) X_0, the movement for eps = 0 with its drawn noise. eps: (H,) its whitened initial state.
            max_steps: steps at most before giving up.

        Returns:
            (base', eps', noise_change, steps): base' = base plus the movement of ``noise_change`` ((steps, H)
            whitened, None when nothing changed), so that ``base' + sum_j eps'_j G_j`` is inside the limits; steps
            taken (0: it was inside).

        Raises:
            ValueError: when ``max_steps`` do not bring it inside.
        """
        eps = np.array(eps, dtype=float, copy=True)
        change = np.zeros_like(base, dtype=float)
        noise_change = np.zeros((self._steps, self.hidden_dim))
        X = base + np.einsum("h,htv->tv", eps, self.G)
        for step in range(max_steps + 1):
            below = POSITION_LOWER_LIMITS - X[:, :7]
            above = X[:, :7] - POSITION_UPPER_LIMITS
            excess = np.maximum(below, above)
            f, j = np.unravel_index(int(np.argmax(excess)), excess.shape)
            if excess[f, j] <= 0.0:
                return (base + change, eps, noise_change if step else None, step)
            if step == max_steps:
                break
            sign = 1.0 if below[f, j] >= above[f, j] else -1.0
            a = self.G[:, f, j]
            noise, moved = (self.noise_directions(0, f) if f > 0 else
                            (np.zeros((0, self._steps, self.hidden_dim)), np.zeros((0,) + X.shape)))
            g = moved[:, f, j]
            norm2 = float(a @ a + g @ g)
            if not norm2 > 0.0:
                break
            alpha = sign * (float(excess[f, j]) + self._LIMIT_OVERSHOOT) / norm2
            eps += alpha * a
            X += alpha * np.einsum("h,htv->tv", a, self.G)
            if g.size:
                delta = alpha * np.tensordot(g, moved, axes=1)
                change += delta
                X += delta
                noise_change += alpha * np.tensordot(g, noise, axes=1)
        raise ValueError(f"the movement could not be brought inside the joint limits in {max_steps} steps "
                         f"(joint {j} at frame {f} is {float(excess[f, j]):.3g} rad outside)")

    @functools.cached_property
    def _output_powers(self) -> np.ndarray:
        """(steps, V, H) B A^j for j = 0 .. steps - 1 (standardised units; computed on first use)."""
        p = self.params
        powers = np.empty((self._steps,) + p["B"].shape)
        powers[0] = p["B"]
        for j in range(1, self._steps):
            powers[j] = powers[j - 1] @ p["A"]
        return powers

    @functools.cached_property
    def _angle_powers(self) -> np.ndarray:
        """(steps, 7, H) C A^j, C the angle rows of B in recorded units."""
        return self._output_powers[:, :7] * self.params["scale"][:7, None]

    def noise_free_mean(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The component's noise-free mean movement split as :meth:`paper_draw` splits a draw: (movement, base,
        eps), with eps = 0 and base = movement."""
        X0 = self._base(np.random.default_rng(0), 0.0)
        return X0, X0, np.zeros(self.hidden_dim)

    def paper_draw(self, random_state=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A movement drawn the paper's way (h_1 and the state noise from their distributions, no observation
        noise, as conditioning leaves it out), split by the linear structure.

        Returns:
            (movement (T, V), base X_0 (T, V), eps (H,)) with movement = X_0 + sum_j eps_j G_j.
        """
        rng = np.random.default_rng(random_state)
        X0 = self._base(rng, 1.0)
        eps = rng.standard_normal(self.hidden_dim)
        return X0 + np.einsum("h,htv->tv", eps, self.G), X0, eps


class TemplateCatchSampler:
    """Catch-conditioned movements of one *template*: a template is a mixture of its components by weight
    (docs/math.md §16), so each search runs on one of its components, drawn by weight from the search's own
    generator (no draw for a template of one component, which searches exactly as :class:`CatchConditionedSampler`
    on that component).

    Args:
        model: a fitted ``balero.learn.BayesianLGSSMMixture``.
        template: the template, in 0..model.n_templates_-1.
        sample_rate, config: as for :class:`CatchConditionedSampler`.
    """

    def __init__(self, model, template: int, *, sample_rate: float = 200.0,
                 config: ConditioningConfig = ConditioningConfig()):
        self.components = model.template_components(template)
        weights = model.weights_[self.components]
        self.probabilities = weights / weights.sum()
        # every movement of the template is played over the template's length, whichever component it comes from
        self.n_timesteps = int(model.template_n_timesteps_[template])
        self.samplers = [CatchConditionedSampler(model, int(k), sample_rate=sample_rate, config=config,
                                                 n_timesteps=self.n_timesteps)
                         for k in self.components]

    def sample_many(self, random_states) -> list[ConditionedMovement]:
        """One catch-conditioned movement per entry of ``random_states`` (each a seed or a Generator).

        Each movement's component is drawn by weight from its own generator; where that component's search
        predicts no catch, a component is drawn again (``ConditioningConfig.component_draws`` draws in all) and
        the generator's stream goes on into the new search. The searches of one round on one component run side
        by side (``CatchConditionedSampler.sample_many``)."""
        rngs = [np.random.default_rng(s) for s in random_states]
        draws = max(self.samplers[0].config.component_draws, 1) if len(self.samplers) > 1 else 1
        results: list = [None] * len(rngs)
        tried = [[] for _ in rngs]
        pending = list(range(len(rngs)))
        for round_ in range(draws):
            picks = {i: 0 if len(self.samplers) == 1 else int(rngs[i].choice(len(self.samplers), p=self.probabilities))
                     for i in pending}
            for j, sampler in enumerate(self.samplers):
                mine = [i for i in pending if picks[i] == j]
                if mine:
                    for i, found in zip(mine, sampler.sample_many([rngs[i] for i in mine])):
                        found.component = int(self.components[j])
                        tried[i].append(found)
            still = []
            for i in pending:
                if tried[i][-1].predicted_catch or round_ == draws - 1:
                    results[i] = self._kept(tried[i])
                else:
                    still.append(i)
            pending = still
            if not pending:
                break
        return results

    @staticmethod
    def _kept(tried: list[ConditionedMovement]) -> ConditionedMovement:
        """The movement kept of one draw's searches: the last (a predicted catch), or the nearest miss of all."""
        if tried[-1].predicted_catch:
            kept = tried[-1]
        else:
            kept = min(tried, key=lambda m: (not np.isfinite(m.predicted_miss_distance), m.predicted_miss_distance))
        return dataclasses.replace(kept, attempts=sum(m.attempts for m in tried),
                                   rollouts=sum(m.rollouts for m in tried), component_draws=len(tried))

    def paper_draws(self, random_states) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
        """One movement drawn the paper's way per entry of ``random_states`` (see
        :meth:`CatchConditionedSampler.paper_draw`), its component drawn by weight as for ``sample_many``.

        Returns:
            per draw, (component, movement, base X_0, eps).
        """
        out = []
        for state in random_states:
            rng = np.random.default_rng(state)
            j = 0 if len(self.samplers) == 1 else int(rng.choice(len(self.samplers), p=self.probabilities))
            out.append((int(self.components[j]), *self.samplers[j].paper_draw(rng)))
        return out

    def sampler_of(self, component: int) -> CatchConditionedSampler:
        """The search of one of the template's components."""
        try:
            return self.samplers[[int(c) for c in self.components].index(int(component))]
        except ValueError:
            raise ValueError(f"component {component} is not one of the template's {list(self.components)}") from None


def sample_catching(model, template: int, n_samples: int = 1, *, random_state=None, sample_rate: float = 200.0,
                    config: ConditioningConfig = ConditioningConfig()) -> list[ConditionedMovement]:
    """``n_samples`` catch-conditioned movements of one template (see :class:`TemplateCatchSampler`)."""
    if isinstance(n_samples, bool) or int(n_samples) != n_samples or n_samples < 1:
        raise ValueError(f"n_samples must be a positive integer, got {n_samples!r}")
    sampler = TemplateCatchSampler(model, template, sample_rate=sample_rate, config=config)
    seeds = np.random.SeedSequence(np.random.default_rng(random_state).integers(2 ** 63)).spawn(int(n_samples))
    return sampler.sample_many(seeds)
