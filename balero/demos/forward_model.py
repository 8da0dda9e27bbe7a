"""The presenter's internal forward model of ball, string and cup: a fast, vectorised point-mass predictor.

A person plays Balero with a rough internal model of where the ball will go; this module is that model.
It predicts, for a batch of candidate cup paths at once, whether the ball would land in the cup. It is used
to search nominals and to re-plan the catch of a varied trial cheaply (thousands of candidates per second);
every trial that is kept is then executed for real in the Drake world (``balero.sim.simulate_episode``),
which alone decides acceptance.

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

import numpy as np

GRAVITY = 9.81


@dataclasses.dataclass(frozen=True)
class CupBallGeometry:
    """Sizes of the cup, string and ball used by the forward model.

    Attributes:
        string_length: anchor to ball centre when taut (m), default 0.40.
        ball_radius: (m), default 0.02.
        inner_radius: inner radius of the cup (m), default 0.04.
        depth: inner depth, bottom surface to rim (m), default 0.075.
        outer_radius: outer radius of the wall (m), default 0.05.
        anchor_below_bottom: the string anchor sits this far below the inner bottom surface (m), default 0.01.
        entry_margin: how far inside the clearance the ball must enter (m), default 0.004.
        swing_damping: relative-velocity damping while the string is taut (1/s), default 0; calibrated
            against the Drake world in :func:`balero.demos.generate.sim_geometry`.
    """

    string_length: float = 0.40
    ball_radius: float = 0.02
    inner_radius: float = 0.04
    depth: float = 0.075
    outer_radius: float = 0.05
    anchor_below_bottom: float = 0.01
    entry_margin: float = 0.004
    swing_damping: float = 0.0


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
        release_time: (P,) s, first time the string went slack for > 50 ms (NaN if never).
        crossing_offset: (P,) m, smallest radial offset of the ball centre at a downward crossing of the rim
            plane before any hit (inf if none); a catch is a crossing inside the clearance.
        clearance: (m) radial offset allowed at entry.
        ball_path: (P, S, 3) ball centre (m) with ``trace=True``, else None.
        hit_depth: (P,) m, how far inside the cup's footprint (outer radius + ball radius) the ball was at its
            deepest overlap with the cup's solid (0 without a hit).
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
            start_time: float = 0.0, trace: bool = False) -> Prediction:
    """Simulates the ball for a batch of cup paths.

    Args:
        cup_positions: (P, S, 3) world positions (m) of the cup's inner bottom centre, sampled every `dt`;
            the ball starts hanging at rest below the first sample.
        dt: sample period and integration step (s); 1e-3 or smaller for accuracy.
        geometry: sizes.
        start_time: time of sample 0 (s), only shifts the reported times.
        trace: also return the ball's path in ``Prediction.ball_path`` (P, S, 3), m; a caught ball is frozen
            at its entry point.

    Returns:
        The :class:`Prediction` for each path.

    Raises:
        ValueError: on a wrong shape or a non-positive dt.
    """
    cup = np.asarray(cup_positions, dtype=float)
    if cup.ndim == 2:
        cup = cup[None]
    if cup.ndim != 3 or cup.shape[2] != 3:
        raise ValueError(f"cup_positions has shape {cup.shape}, expected (P, S, 3)")
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    g = geometry
    n_paths, n_steps, _ = cup.shape
    anchor_offset = np.array([0.0, 0.0, -g.anchor_below_bottom])
    target_offset = np.array([0.0, 0.0, g.ball_radius + 0.003])
    cup_vel = np.gradient(cup, dt, axis=1)

    ball = cup[:, 0] + anchor_offset - np.array([0.0, 0.0, g.string_length])
    vel = np.zeros((n_paths, 3))
    alive = np.ones(n_paths, bool)           # still flying (not caught, not hit)
    caught = np.zeros(n_paths, bool)
    hit = np.zeros(n_paths, bool)
    entry_time = np.full(n_paths, np.nan)
    entry_offset = np.full(n_paths, np.nan)
    min_dist = np.full(n_paths, np.inf)
    release_time = np.full(n_paths, np.nan)
    slack_steps = np.zeros(n_paths, int)
    clearance = g.inner_radius - g.ball_radius - g.entry_margin
    gvec = np.array([0.0, 0.0, -GRAVITY * dt])
    prev_rel = ball - cup[:, 0]
    crossing_offset = np.full(n_paths, np.inf)
    hit_depth = np.zeros(n_paths)
    ball_path = None
    if trace:
        ball_path = np.empty((n_paths, n_steps, 3))
        ball_path[:, 0] = ball

    for s in range(1, n_steps):
        vel[alive] += gvec
        # Velocity-level constraint first (the string as it is now: no outward relative velocity when taut),
        # then the position step, then the position-level projection against drift. Projecting positions
        # only is first order in dt and let the taut swings drift by ~2 cm over 2 s at 1 ms; this scheme
        # agrees with the Drake world to a few mm over the same swings.
        d = ball - (cup[:, s - 1] + anchor_offset)
        dist = np.linalg.norm(d, axis=1)
        taut = alive & (dist >= g.string_length - 1e-6)
        if taut.any():
            n = d[taut] / dist[taut, None]
            radial = np.einsum("ij,ij->i", vel[taut] - cup_vel[taut, s], n)
            vel[taut] -= np.maximum(radial, 0.0)[:, None] * n
        ball = np.where(alive[:, None], ball + vel * dt, ball)
        anchor = cup[:, s] + anchor_offset
        d = ball - anchor
        dist = np.linalg.norm(d, axis=1)
        over = alive & (dist > g.string_length)
        if over.any():
            n = d[over] / dist[over, None]
            ball[over] = anchor[over] + n * g.string_length
            radial = np.einsum("ij,ij->i", vel[over] - cup_vel[over, s], n)
            vel[over] -= np.maximum(radial, 0.0)[:, None] * n
        taut = taut | over
        slack_steps = np.where(taut, 0, slack_steps + 1)
        newly_released = np.isnan(release_time) & (slack_steps == int(0.05 / dt))
        release_time[newly_released] = start_time + (s - int(0.05 / dt)) * dt

        rel = ball - cup[:, s]
        rho = np.hypot(rel[:, 0], rel[:, 1])
        prho = np.hypot(prev_rel[:, 0], prev_rel[:, 1])
        descending = alive & (rel[:, 2] < prev_rel[:, 2]) & (rel[:, 2] > 0.0)
        min_dist = np.minimum(min_dist, np.where(descending, np.linalg.norm(rel - target_offset, axis=1), np.inf))
        # Entry: the centre crosses the rim plane downwards, inside the clearance.
        crossing = alive & (prev_rel[:, 2] >= g.depth) & (rel[:, 2] < g.depth)
        enter = crossing & ~hit & (np.maximum(rho, prho) < clearance)
        crossing_offset = np.where(crossing & ~hit, np.minimum(crossing_offset, np.maximum(rho, prho)),
                                   crossing_offset)
        # Outside contact: the ball overlaps the cup's solid (wall or bottom) without having entered.
        overlap = alive & ~enter & (rel[:, 2] < g.depth + g.ball_radius) & \
            (rel[:, 2] > -g.anchor_below_bottom - g.ball_radius) & \
            (rho < g.outer_radius + g.ball_radius) & \
            ((rho > g.inner_radius - g.ball_radius) | (rel[:, 2] < g.ball_radius))
        caught |= enter
        entry_time[enter] = start_time + s * dt
        entry_offset[enter] = rho[enter]
        # A hit ends the chance of a catch but the flight is followed on (ignoring the collision), so the
        # miss distance stays a smooth objective for the search.
        hit |= overlap
        hit_depth = np.where(overlap, np.maximum(hit_depth, g.outer_radius + g.ball_radius - rho), hit_depth)
        alive &= ~enter
        prev_rel = rel
        if trace:
            ball_path[:, s] = ball
        elif not alive.any():
            break
    min_dist[caught] = 0.0
    # A ball that never comes down above the cup bottom: its closest approach at any time, plus a step.
    never = ~np.isfinite(min_dist)
    if never.any():
        min_dist[never] = 0.2 + np.linalg.norm(ball[never] - cup[never, -1] - target_offset, axis=1)
    return Prediction(caught=caught, entry_time=entry_time, entry_offset=entry_offset,
                      min_distance=min_dist, hit_outside=hit, release_time=release_time,
                      crossing_offset=crossing_offset, clearance=clearance, ball_path=ball_path,
                      hit_depth=hit_depth)
