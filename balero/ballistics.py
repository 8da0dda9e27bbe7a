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


def touches_cup(z, rho, g: CupBallGeometry = SIM_GEOMETRY):
    """Whether a ball centre at height ``z`` above the cup's inner bottom and radial offset ``rho`` from its axis
    (m, arrays alike) overlaps the cup's solid (wall or bottom), the cup upright."""
    return _touches(z, rho, g.depth, g.ball_radius, g.outer_radius, g.inner_radius, g.anchor_below_bottom)


@numba.njit(cache=True)
def _touches(z, rho, depth, ball_radius, outer_radius, inner_radius, anchor_below_bottom):  # pragma: no cover
    """:func:`touches_cup` with the sizes spelt out: for scalars (the compiled scoring, per step) and arrays."""
    return ((z < depth + ball_radius) & (z > -anchor_below_bottom - ball_radius) & (rho < outer_radius + ball_radius)
            & ((rho > inner_radius - ball_radius) | (z < ball_radius)))


def _score(ball, taut, cup, dt, g: CupBallGeometry, start_time) -> tuple[Prediction, np.ndarray]:
    """Catch, entry, hits, miss distance and release of each path from its whole flight (see :class:`Prediction`).

    A catch is the first downward crossing of the rim plane inside the clearance, unless the ball met the cup's
    outside at an earlier step; the ball counts as flying up to and including its entry step. Read off the flight
    by :func:`_score_paths` (compiled: as NumPy array passes over the whole flight it was most of a
    catch-conditioned search's time after the compiled flight).

    Returns:
        (the prediction, the entry step of each path (meaningful where caught)).
    """
    n_steps, n_paths, _ = ball.shape
    clearance = g.inner_radius - g.ball_radius - g.entry_margin
    window = int(0.05 / dt)  # the string slack this long (s) is a release
    out = _score_paths(np.ascontiguousarray(ball), np.ascontiguousarray(cup), np.ascontiguousarray(taut),
                       float(g.depth), float(g.ball_radius), float(g.outer_radius), float(g.inner_radius),
                       float(g.anchor_below_bottom), float(clearance), window)
    caught, entry_row, entry_offset, min_dist, hit, hit_depth, crossing_offset, release_row = out
    entry_time = np.where(caught, start_time + (entry_row + 1) * dt, np.nan)
    entry_offset = np.where(caught, entry_offset, np.nan)
    release_time = np.where(release_row >= 0, start_time + (release_row + 1 - window) * dt, np.nan)
    prediction = Prediction(caught=caught, entry_time=entry_time, entry_offset=entry_offset, min_distance=min_dist,
                            hit_outside=hit, release_time=release_time, crossing_offset=crossing_offset,
                            clearance=clearance, hit_depth=hit_depth)
    return prediction, entry_row + 1


@numba.njit(cache=True)
def _score_paths(ball, cup, taut, depth, ball_radius, outer_radius, inner_radius, anchor_below_bottom, clearance,
                 window):  # pragma: no cover
    """Per path, from the flight ``ball`` (S, P, 3), the cup ``cup`` (P, S, 3) and the string's ``taut`` (S, P):
    caught, entry row (its step less one; S - 1 where not caught), entry offset, miss distance, hit, hit depth,
    crossing offset, and the row of the release (-1 if none), as :func:`_score` defines them.

    Rows are steps 1..S-1 (row r: the step from r to r + 1). Contacts count before the first entry only, and so do
    crossings (up to and including the first contact's row); the miss distance is taken over every descending
    row of a missed ball. Written per path and row in the order of the NumPy passes it replaced (norms summed
    x, y, z), so the numbers are the same."""
    n_steps, n_paths, _ = ball.shape
    rows = n_steps - 1
    target_z = ball_radius + 0.003
    caught = np.zeros(n_paths, np.bool_)
    entry_row = np.full(n_paths, rows, np.int64)
    entry_offset = np.zeros(n_paths)
    min_dist = np.full(n_paths, np.inf)
    hit = np.zeros(n_paths, np.bool_)
    hit_depth = np.zeros(n_paths)
    crossing_offset = np.full(n_paths, np.inf)
    release_row = np.full(n_paths, -1, np.int64)
    footprint = outer_radius + ball_radius
    for p in range(n_paths):
        # first pass: the first entry and the first contact (without an entry at the same row)
        first_inside, first_solid = rows, rows
        z_before = ball[0, p, 2] - cup[p, 0, 2]
        rho_before = math.hypot(ball[0, p, 0] - cup[p, 0, 0], ball[0, p, 1] - cup[p, 0, 1])
        for r in range(rows):
            s = r + 1
            x, y, z = ball[s, p, 0] - cup[p, s, 0], ball[s, p, 1] - cup[p, s, 1], ball[s, p, 2] - cup[p, s, 2]
            rho = math.hypot(x, y)
            inside = z_before >= depth and z < depth and max(rho, rho_before) < clearance
            if inside and first_inside == rows:
                first_inside = r
            solid = _touches(z, rho, depth, ball_radius, outer_radius, inner_radius, anchor_below_bottom)
            if solid and not inside and first_solid == rows:
                first_solid = r
            if first_inside < rows and first_solid < rows:
                break
            z_before, rho_before = z, rho
        is_caught = first_inside < rows and first_inside < first_solid
        caught[p] = is_caught
        last_alive = first_inside if is_caught else rows
        if is_caught:
            entry_row[p] = first_inside
        # second pass: what the flight did while the ball flew
        z_before = ball[0, p, 2] - cup[p, 0, 2]
        rho_before = math.hypot(ball[0, p, 0] - cup[p, 0, 0], ball[0, p, 1] - cup[p, 0, 1])
        last_taut = 0
        for r in range(rows):
            s = r + 1
            x, y, z = ball[s, p, 0] - cup[p, s, 0], ball[s, p, 1] - cup[p, s, 1], ball[s, p, 2] - cup[p, s, 2]
            rho = math.hypot(x, y)
            alive = r <= last_alive
            if is_caught and r == first_inside:
                entry_offset[p] = rho
            if not is_caught:
                if _touches(z, rho, depth, ball_radius, outer_radius, inner_radius, anchor_below_bottom):
                    hit[p] = True
                    hit_depth[p] = max(hit_depth[p], footprint - rho)
                if z < z_before and z > 0.0:
                    dz = z - target_z
                    distance = math.sqrt((x * x + y * y) + dz * dz)
                    min_dist[p] = min(min_dist[p], distance)
            if alive and r <= first_solid and z_before >= depth and z < depth:
                crossing_offset[p] = min(crossing_offset[p], max(rho, rho_before))
            if release_row[p] < 0:
                if taut[s, p] or not alive:
                    last_taut = s
                if s - last_taut == window:
                    release_row[p] = r
            z_before, rho_before = z, rho
        if is_caught:
            min_dist[p] = 0.0
        elif not math.isfinite(min_dist[p]):
            # A ball that never comes down above the cup bottom: its closest approach at any time, plus a step.
            s = rows
            x, y = ball[s, p, 0] - cup[p, s, 0], ball[s, p, 1] - cup[p, s, 1]
            dz = ball[s, p, 2] - cup[p, s, 2] - target_z
            min_dist[p] = 0.2 + math.sqrt((x * x + y * y) + dz * dz)
    return caught, entry_row, entry_offset, min_dist, hit, hit_depth, crossing_offset, release_row
