"""The internal model of ball, string and cup: a fast point-mass predictor for batches of cup paths, and its sizes.

A person plays Balero with a rough internal model of where the ball will go; this module is that model.
It predicts, for a batch of candidate cup paths at once, whether the ball would land in the cup. The presenter
(``balero.demos``) uses it to search nominals and to re-plan the catch of a varied trial cheaply (thousands of
candidates per second), and catch conditioning (``balero.conditioning``) to search a template's movements;
every trial that is kept is then executed for real in the Drake world (``balero.sim.simulate_episode``),
which alone decides acceptance. This module needs neither Drake nor the presenter: its sizes
(:data:`SIM_GEOMETRY`) come from the arm and ball models' constants (``models/generate_models.py``).

Model (all in the world frame, z up, the cup held upright):

* the ball is a point mass under gravity, with radius ``ball_radius`` for the geometric tests;
* the string is inextensible and one-sided: when the ball-anchor distance exceeds ``string_length`` the ball
  is projected back onto the sphere and its outward relative velocity removed (a perfectly inelastic
  snap, like SAP's one-sided limit with no restitution);
* a catch is the ball centre entering the cup's opening from above, at least ``entry_margin`` inside the
  clearance ``inner_radius - ball_radius``; a ball that meets the cup's outside first is a miss.
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np

from balero.models import generate_models as _models

GRAVITY = 9.81
DT = 1e-3
"""Integration step of the forward model during the presenter's searches (s)."""


@dataclasses.dataclass(frozen=True)
class CupBallGeometry:
    """Sizes of the cup, string and ball used by the forward model; the defaults are the Drake world's.

    Attributes:
        string_length: anchor to ball centre when taut (m), default ``STRING_LENGTH`` (0.40).
        ball_radius: (m), default ``BALL_RADIUS`` (0.02).
        inner_radius: inner radius of the cup (m), default ``CUP_INNER_RADIUS`` (0.04).
        depth: inner depth, bottom surface to rim (m), default ``CUP_INNER_DEPTH`` (0.075).
        outer_radius: outer radius of the wall (m), default ``CUP_INNER_RADIUS + CUP_WALL`` (0.05).
        anchor_below_bottom: the string anchor sits this far below the inner bottom surface (m), default
            ``CUP_WALL`` (0.01): the anchor is the cup's outer bottom centre.
        entry_margin: how far inside the clearance the ball must enter (m), default 0.004.
        swing_damping: unused: the model has no damping of the swing, like the Drake world's string
            (``BaleroConfig.string_damping`` defaults to 0). Kept, at 0, because datasets record this geometry.
    """

    string_length: float = _models.STRING_LENGTH
    ball_radius: float = _models.BALL_RADIUS
    inner_radius: float = _models.CUP_INNER_RADIUS
    depth: float = _models.CUP_INNER_DEPTH
    outer_radius: float = _models.CUP_INNER_RADIUS + _models.CUP_WALL
    anchor_below_bottom: float = _models.CUP_WALL
    entry_margin: float = 0.004
    swing_damping: float = 0.0


SIM_GEOMETRY = CupBallGeometry()
"""The Drake world's cup, ball and string (models/generate_models.py), as the presenter and conditioning use it."""


@dataclasses.dataclass
class Prediction:
    """What the forward model predicts for a batch of P cup paths.

    Attributes:
        caught: (P,) bool, the ball enters the cup from above.
        entry_time: (P,) s, NaN where not caught.
        entry_offset: (P,) m, radial distance of the ball centre from the cup axis at entry (NaN if none).
        min_distance: (P,) m, smallest distance from the ball centre to a point just above the cup bottom while
            the ball comes down relative to the cup, ignoring collisions with the cup (0 where caught).
        hit_outside: (P,) bool, the ball met the outside of the cup before any entry (no catch after that).
        release_time: (P,) s, first time the string went slack for > 50 ms while the ball flew (NaN if never).
        crossing_offset: (P,) m, smallest radial offset of the ball centre at a downward crossing of the rim
            plane before any hit (inf if none); a catch is a crossing inside the clearance.
        clearance: (m) radial offset allowed at entry.
        ball_path: (P, S, 3) ball centre (m) with ``trace=True``, else None.
        hit_depth: (P,) m, how far inside the cup's footprint (outer radius + ball radius) the ball was at its
            deepest overlap with the cup's solid (0 without a hit).
        final_velocity: (P, 3) m/s, the ball's velocity at the last sample: with the last sample of
            ``ball_path``, the state a later prediction can continue from.
    """

    caught: np.ndarray
    entry_time: np.ndarray
    entry_offset: np.ndarray
    min_distance: np.ndarray
    hit_outside: np.ndarray
    release_time: np.ndarray
    crossing_offset: np.ndarray
    clearance: float
    ball_path: np.ndarray | None = None
    hit_depth: np.ndarray | None = None
    final_velocity: np.ndarray | None = None

    def select(self, index) -> "Prediction":
        """The prediction of the paths ``index`` (a slice, integer or boolean array) only."""
        return dataclasses.replace(self, **{f.name: getattr(self, f.name)[index] for f in dataclasses.fields(self)
                                            if isinstance(getattr(self, f.name), np.ndarray)})

    def cost(self) -> np.ndarray:
        """A search objective (P,) in m, lower is better, nearly continuous across the catch boundary.

        A catch scores ``entry_offset - clearance - 0.02`` (better centred is better, always < -0.02); a miss
        scores its ``min_distance``, measured on the ball's flight as if the cup were not there (so a near miss
        through the wall still says how near it was).
        """
        caught_cost = np.nan_to_num(self.entry_offset) - self.clearance - 0.02
        # A hit costs a step plus how deep into the cup's footprint the ball went, so the search is pushed to
        # launch the ball beside the cup rather than through it.
        miss_cost = self.min_distance + np.where(self.hit_outside, 0.01 + self.hit_depth, 0.0)
        return np.where(self.caught, caught_cost, miss_cost)


def predict(cup_positions: np.ndarray, dt: float, geometry: CupBallGeometry = CupBallGeometry(),
            start_time: float = 0.0, trace: bool = False, ball_start=None) -> Prediction:
    """Simulates the ball for a batch of cup paths.

    Args:
        cup_positions: (P, S, 3) world positions (m) of the cup's inner bottom centre, sampled every `dt`;
            the ball starts hanging at rest below the first sample unless ``ball_start`` is given.
        dt: sample period and integration step (s); 1e-3 or smaller for accuracy.
        geometry: sizes.
        start_time: time of sample 0 (s), only shifts the reported times.
        trace: also return the ball's path in ``Prediction.ball_path`` (P, S, 3), m; a caught ball is frozen
            at its entry point.
        ball_start: ``(position, velocity)`` of the ball centre at sample 0 (m, m/s; world), each (3,) for
            every path or (P, 3): the ball as it was observed (a robot re-planning in flight), instead of
            hanging at rest. A position beyond the string's reach is pulled back onto it at the first step.

    Returns:
        The :class:`Prediction` for each path.

    Raises:
        ValueError: on a wrong shape, a non-finite ball start or a non-positive dt.
    """
    cup = np.asarray(cup_positions, dtype=float)
    if cup.ndim == 2:
        cup = cup[None]
    if cup.ndim != 3 or cup.shape[2] != 3:
        raise ValueError(f"cup_positions has shape {cup.shape}, expected (P, S, 3)")
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    start = None if ball_start is None else _ball_start(ball_start, cup.shape[0])
    ball, taut, final_velocity = _fly(cup, dt, geometry, start)
    pred, entry_step = _score(ball, taut, cup, dt, geometry, start_time)
    pred.final_velocity = final_velocity
    if trace:
        for p in np.nonzero(pred.caught)[0]:
            ball[entry_step[p] + 1:, p] = ball[entry_step[p], p]  # a caught ball is frozen at its entry point
        pred.ball_path = ball.transpose(1, 0, 2).copy()
    return pred


def fly(cup_positions: np.ndarray, dt: float, geometry: CupBallGeometry = CupBallGeometry(),
        ball_start=None) -> tuple[np.ndarray, np.ndarray]:
    """The ball's flight on the string alone, ignoring the cup (no catch, no hit): what a state estimator
    predicts from frame to frame. Integrated as :func:`predict` does.

    Args:
        cup_positions: (P, S, 3) as for :func:`predict`. dt: (s). geometry: sizes.
        ball_start: (position, velocity) at sample 0 as for :func:`predict`; default hanging at rest.

    Returns:
        (ball path (P, S, 3), m; the ball's velocity at the last sample (P, 3), m/s).
    """
    cup = np.asarray(cup_positions, dtype=float)
    if cup.ndim != 3 or cup.shape[2] != 3:
        raise ValueError(f"cup_positions has shape {cup.shape}, expected (P, S, 3)")
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    start = None if ball_start is None else _ball_start(ball_start, cup.shape[0])
    balls, _, velocity = _fly(cup, dt, geometry, start)
    return balls.transpose(1, 0, 2), velocity


def _ball_start(ball_start, n_paths: int) -> tuple[np.ndarray, np.ndarray]:
    """``(position, velocity)`` broadcast to (P, 3) each, checked."""
    try:
        position, velocity = ball_start
    except (TypeError, ValueError):
        raise ValueError("ball_start must be a pair (position, velocity)") from None
    out = []
    for name, value in (("position", position), ("velocity", velocity)):
        value = np.asarray(value, dtype=float)
        if value.shape not in ((3,), (n_paths, 3)):
            raise ValueError(f"ball_start's {name} has shape {value.shape}, expected (3,) or ({n_paths}, 3)")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"ball_start's {name} must be finite, got {value}")
        out.append(np.array(np.broadcast_to(value, (n_paths, 3))))
    return out[0], out[1]


def _fly(cup: np.ndarray, dt: float, g: CupBallGeometry, start=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ball's flight on the string for every path and step, ignoring the cup.

    Only the dynamics are stepped here (:func:`_step_flights`, compiled); whether and when the ball is caught or
    meets the cup is read off the whole flight afterwards (:func:`_score`). A caught ball's flight is simply
    followed on: nothing after its entry is reported.

    ``start`` is the ball's (position, velocity) at step 0, each (P, 3); default hanging at rest on a taut string.

    Returns:
        (ball (S, P, 3): ball centre, m; taut (S, P): the string was taut in that step; the ball's velocity at
        the last step (P, 3), m/s).
    """
    n_paths, n_steps, _ = cup.shape
    # time-major (S, P, 3), as _score reads them
    anchors = np.ascontiguousarray((cup + np.array([0.0, 0.0, -g.anchor_below_bottom])).transpose(1, 0, 2))
    cup_vel = np.ascontiguousarray(np.gradient(cup, dt, axis=1).transpose(1, 0, 2))
    if start is None:
        ball = anchors[0] - np.array([0.0, 0.0, g.string_length])
        vel = np.zeros((n_paths, 3))
    else:
        ball, vel = start[0].copy(), start[1].copy()
    balls = np.empty((n_steps, n_paths, 3))
    taut = np.zeros((n_steps, n_paths), np.bool_)
    _step_flights(anchors, cup_vel, ball, vel, float(dt), float(g.string_length), GRAVITY, balls, taut)
    return balls, taut, vel


@numba.njit(cache=True)
def _step_flights(anchors, cup_vel, ball, vel, dt, length, gravity, balls, taut_steps):  # pragma: no cover
    """Steps every path's ball through all steps, in place: ``ball`` and ``vel`` (P, 3) from the start state to
    the last step's, ``balls`` (S, P, 3) and ``taut_steps`` (S, P) filled.

    Per step: velocity-level constraint first (the string as it is now: no outward relative velocity when taut),
    then the position step, then the position-level projection against drift. Projecting positions only is
    first order in dt and let the taut swings drift by ~2 cm over 2 s at 1 ms; this scheme agrees with the Drake
    world to a few mm over the same swings. Compiled (numba) because a step is a few dozen flops a path: NumPy's
    per-call overhead was all of a re-planning update's budget. The arithmetic is written in the order of the
    vectorised NumPy scheme it replaced (norms summed x, y, z; no fused multiply-adds), so the flights are the
    same to the last bit, which ``tests/demos/test_demos_forward_model.py`` checks against the step-by-step oracle.
    """
    n_steps, n_paths, _ = anchors.shape
    taut_limit = length - 1e-6
    dv_z = -gravity * dt
    for p in range(n_paths):
        x0, x1, x2 = ball[p, 0], ball[p, 1], ball[p, 2]
        v0, v1, v2 = vel[p, 0], vel[p, 1], vel[p, 2]
        balls[0, p, 0], balls[0, p, 1], balls[0, p, 2] = x0, x1, x2
        for s in range(1, n_steps):
            v2 = v2 + dv_z
            d0, d1, d2 = x0 - anchors[s - 1, p, 0], x1 - anchors[s - 1, p, 1], x2 - anchors[s - 1, p, 2]
            dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            taut = dist >= taut_limit  # a ball exactly at its anchor (dist 0) is never taut
            if taut:
                n0, n1, n2 = d0 / dist, d1 / dist, d2 / dist
                radial = _dot(v0 - cup_vel[s, p, 0], v1 - cup_vel[s, p, 1], v2 - cup_vel[s, p, 2], n0, n1, n2)
                if radial > 0.0:
                    v0, v1, v2 = v0 - radial * n0, v1 - radial * n1, v2 - radial * n2
            x0, x1, x2 = x0 + v0 * dt, x1 + v1 * dt, x2 + v2 * dt
            d0, d1, d2 = x0 - anchors[s, p, 0], x1 - anchors[s, p, 1], x2 - anchors[s, p, 2]
            dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            over = dist > length
            if over:
                n0, n1, n2 = d0 / dist, d1 / dist, d2 / dist
                x0, x1, x2 = anchors[s, p, 0] + n0 * length, anchors[s, p, 1] + n1 * length, \
                    anchors[s, p, 2] + n2 * length
                radial = _dot(v0 - cup_vel[s, p, 0], v1 - cup_vel[s, p, 1], v2 - cup_vel[s, p, 2], n0, n1, n2)
                if radial > 0.0:
                    v0, v1, v2 = v0 - radial * n0, v1 - radial * n1, v2 - radial * n2
            taut_steps[s, p] = taut or over
            balls[s, p, 0], balls[s, p, 1], balls[s, p, 2] = x0, x1, x2
        vel[p, 0], vel[p, 1], vel[p, 2] = v0, v1, v2


@numba.njit(cache=True, inline="always")
def _dot(a0, a1, a2, b0, b1, b2):  # pragma: no cover
    """a . b summed as NumPy's einsum sums three products on x86-64 (x and z first): the order the oracle uses."""
    return (a0 * b0 + a2 * b2) + a1 * b1


def _norm(x: np.ndarray, axis: int) -> np.ndarray:
    """Euclidean norm along ``axis``: ``np.linalg.norm``'s own formula, without its per-call checks."""
    return np.sqrt(np.add.reduce(x * x, axis=axis))


def _first(mask: np.ndarray) -> np.ndarray:
    """Index of the first True along axis 0 of (S, P), S where there is none."""
    return np.where(mask.any(axis=0), np.argmax(mask, axis=0), mask.shape[0])


def touches_cup(z, rho, g: CupBallGeometry = SIM_GEOMETRY):
    """Whether a ball centre at height ``z`` above the cup's inner bottom and radial offset ``rho`` from its axis
    (m, arrays alike) overlaps the cup's solid (wall or bottom), the cup upright."""
    return ((z < g.depth + g.ball_radius) & (z > -g.anchor_below_bottom - g.ball_radius)
            & (rho < g.outer_radius + g.ball_radius) & ((rho > g.inner_radius - g.ball_radius) | (z < g.ball_radius)))


def _score(ball, taut, cup, dt, g: CupBallGeometry, start_time) -> tuple[Prediction, np.ndarray]:
    """Catch, entry, hits, miss distance and release of each path from its whole flight (see :class:`Prediction`).

    A catch is the first downward crossing of the rim plane inside the clearance, unless the ball met the cup's
    outside at an earlier step; the ball counts as flying (``alive``) up to and including its entry step.

    Returns:
        (the prediction, the entry step of each path (meaningful where caught)).
    """
    n_steps, n_paths, _ = ball.shape
    rel = ball - cup.transpose(1, 0, 2)
    columns = np.arange(n_paths)
    clearance = g.inner_radius - g.ball_radius - g.entry_margin
    target_offset = np.array([0.0, 0.0, g.ball_radius + 0.003])
    z = rel[..., 2]
    rho = np.hypot(rel[..., 0], rel[..., 1])
    # per step s >= 1 (row s - 1 below): the step from s - 1 to s
    z_now, z_before, rho_now = z[1:], z[:-1], rho[1:]
    wide = np.maximum(rho_now, rho[:-1])
    crossing = (z_before >= g.depth) & (z_now < g.depth)
    inside = crossing & (wide < clearance)
    solid = touches_cup(z_now, rho_now, g)
    first_inside = _first(inside)
    first_solid = _first(solid & ~inside)
    # entry needs no contact before it (at the entry step itself the ball is inside, not touching)
    caught = (first_inside < n_steps - 1) & (first_inside < first_solid)
    entry_row = np.where(caught, first_inside, n_steps - 1)
    entry_time = np.full(n_paths, np.nan)
    entry_offset = np.full(n_paths, np.nan)
    entry_time[caught] = start_time + (entry_row[caught] + 1) * dt
    entry_offset[caught] = rho_now[entry_row[caught], columns[caught]]
    rows = np.arange(n_steps - 1)[:, None]
    alive = rows <= np.where(caught, entry_row, n_steps)[None, :]  # still flying during that step
    # A missed ball: every contact with the solid counts (a hit ends the chance of a catch, the flight goes on).
    touch = solid & ~caught[None, :]
    hit = touch.any(axis=0)
    hit_depth = np.max(np.where(touch, g.outer_radius + g.ball_radius - rho_now, 0.0), axis=0, initial=0.0)
    # crossings count until the first contact (the crossing at that step still does)
    before_hit = rows <= first_solid[None, :]
    crossed = crossing & alive & before_hit
    crossing_offset = np.min(np.where(crossed, wide, np.inf), axis=0, initial=np.inf)
    descending = (z_now < z_before) & (z_now > 0.0)
    distance = _norm(rel[1:] - target_offset, axis=2)
    min_dist = np.min(np.where(descending, distance, np.inf), axis=0, initial=np.inf)
    min_dist[caught] = 0.0
    never = ~np.isfinite(min_dist)
    if never.any():
        # A ball that never comes down above the cup bottom: its closest approach at any time, plus a step.
        min_dist[never] = 0.2 + _norm(rel[-1, never] - target_offset, axis=1)
    # after its entry a caught ball's string is of no interest: those steps neither release nor count as slack
    release_time = _release_times(taut[1:] | ~alive, dt, start_time)
    prediction = Prediction(caught=caught, entry_time=entry_time, entry_offset=entry_offset, min_distance=min_dist,
                            hit_outside=hit, release_time=release_time, crossing_offset=crossing_offset,
                            clearance=clearance, hit_depth=hit_depth)
    return prediction, entry_row + 1


def _release_times(taut: np.ndarray, dt: float, start_time: float) -> np.ndarray:
    """First time (s) the string stayed slack for 50 ms, NaN if never; ``taut`` (S - 1, P) for steps 1..S-1."""
    window = int(0.05 / dt)
    steps = np.arange(1, taut.shape[0] + 1)[:, None]
    last_taut = np.maximum.accumulate(np.where(taut, steps, 0), axis=0)  # step 0 counts as taut
    slack = steps - last_taut
    first = _first(slack == window)
    out = np.full(taut.shape[1], np.nan)
    ok = first < taut.shape[0]
    out[ok] = start_time + (first[ok] + 1 - window) * dt
    return out
