"""The forward model's first, step-by-step implementation, kept as the oracle for the vectorised one.

This is ``balero.ballistics.predict`` as it was up to 2026-12-15 (the presenter's nominals, the shipped
dataset and the study's catch-conditioned movements were all computed with it). The tests check that the
present implementation gives the same numbers.
"""

import numpy as np

from balero.ballistics import GRAVITY, CupBallGeometry, Prediction


def reference_predict(cup, dt: float, geometry: CupBallGeometry = CupBallGeometry(), start_time: float = 0.0,
                      trace: bool = False) -> Prediction:
    """``forward_model.predict``'s arguments and result, computed step by step; cup is (P, S, 3) here."""
    cup = np.asarray(cup, dtype=float)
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
