"""The simulated presenter: varied, successful demonstrations, each executed in the Drake world.

One trial of style k (:func:`perform_trial`):

1. draw the intent around the style's nominal (:func:`balero.demos.variability.sample_intent`);
2. re-plan the catch under the trial's own motor noise until the presenter's forward model predicts a catch
   (:func:`balero.demos.variability.replan_catch`); it returns up to four distinct predicted catches, tried
   in the world best first;
3. map the cup path to the 7 joints (:class:`balero.demos.ik.CupIK`: Drake InverseKinematics for the start
   posture, differential IK with a posture term for the movement), rejecting plans outside the joint-speed
   limits, off the path, or with a tilted cup at the catch;
4. execute the commanded joint trajectory with ``balero.sim.simulate_episode(..., correction=False)``, the
   same controller the templates use; keep the trial only if the ball is caught;
5. record it (:func:`balero.demos.recording.record`).

A trial that fails at any step is discarded and a new intent drawn (up to ``max_attempts``); every attempt is
counted, so the acceptance rate per style is honest. Trials are independent and seeded from
``numpy.random.SeedSequence(seed).spawn(n)``, so the dataset does not depend on ``jobs`` or scheduling.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from balero import sim
from balero import ballistics
from balero.demos import ik, recording, styles, variability
from balero.demos.dataset import Demonstrations
from balero.parallel import imap

DEFAULT_COUNTS = (16, 18, 12, 14, 12, 14, 12, 14, 12)
"""Trials per style in the default 124-trial dataset (uneven, as real data would be; notes §3)."""

HOLD_BEFORE = 0.5
"""Quiet hold at the start of every commanded trajectory, before the style's own rest (s)."""
EPISODE_LENGTH = 4.2
"""Length of every commanded trajectory (s): the longest window start (0.5 + 0.5 s) plus the 3 s window, plus
margin for the velocity filter; the arm holds its final posture after the movement."""
COMMAND_PERIOD = 0.01
"""Sampling of the commanded joint trajectory (s); balero.sim smooths it with 25 ms knots."""
MAX_CATCH_TILT = 0.10
"""Largest cup tilt (rad) allowed around the catch."""


@dataclasses.dataclass(frozen=True)
class GeneratorConfig:
    """How the presenter works.

    Attributes:
        variability: the human variability sizes.
        workspace: the arm's cup workspace for re-planning.
        geometry: forward-model sizes; default the Drake world's (:data:`balero.ballistics.SIM_GEOMETRY`).
        max_attempts: intents tried per trial before the slot is given up, default 40.
        replan_generations: CMA-ES generations of the catch re-planning, default 20.
        replan_popsize: its population, default 10.
        alternatives: predicted catches of one re-planning tried in the Drake world, best first, default 4.
        sim_config: the Drake world; default ``balero.sim.BaleroConfig()``.
    """

    variability: variability.VariabilityModel = variability.VariabilityModel()
    workspace: styles.Workspace = styles.Workspace()
    geometry: ballistics.CupBallGeometry = ballistics.SIM_GEOMETRY
    max_attempts: int = 40
    replan_generations: int = 20
    replan_popsize: int = 10
    alternatives: int = 4
    sim_config: sim.BaleroConfig | None = None


CUT_RULE = (f"from {recording.PREROLL} s before the onset (first frame with an estimated joint speed > "
            f"{recording.ONSET_SPEED} rad/s) to {recording.TAIL} s after the declared catch")
"""The cut rule in words, as stored in a dataset's ``info["cut_rule"]``."""


def replanned_count(label: int) -> int:
    """Via-points re-planned: the catch and the one before it (the last swing or jerk, moved half as much)."""
    return 2


@dataclasses.dataclass
class Trial:
    """One accepted trial: its recording, command and what it took."""

    label: int
    recording: recording.Recording
    commanded: tuple
    catch_time: float
    seed: int
    attempts: int
    stats: dict
    meta: dict


@dataclasses.dataclass
class Attempts:
    """Counts of one trial slot's attempts, by the step that ended them."""

    intents: int = 0
    replan_failed: int = 0
    ik_failed: int = 0
    sim_missed: int = 0
    record_failed: int = 0
    accepted: int = 0
    forward_rollouts: int = 0
    drake_episodes: int = 0
    seconds: float = 0.0


_WORKER: dict = {}


def _ik() -> ik.CupIK:
    """This process's inverse-kinematics solver (its control plant is built once per worker)."""
    solver = _WORKER.get("ik")
    if solver is None:
        solver = _WORKER["ik"] = ik.CupIK()
    return solver


def plan_commanded(params: styles.StyleParams, intent: variability.Intent, model: variability.VariabilityModel):
    """The joint trajectory of a planned trial.

    Returns:
        (JointTrajectory at ``COMMAND_PERIOD``, episode times (S,) of the 1 kHz cup path, world cup path (S, 3)).
    """
    solver = _ik()
    times = np.arange(0.0, EPISODE_LENGTH + 1e-9, sim.BaleroConfig().time_step)
    offsets = variability.noisy_path(params, times - HOLD_BEFORE, intent.noise_seed, model)
    path = solver.default_cup_position + intent.start_offset + offsets
    posture = np.clip(solver.q_default + intent.posture_offset, solver.lower, solver.upper)
    q_start = solver.solve_start(path[0], posture)
    # The null space is pulled to the start posture itself (already the upright posture nearest the trial's
    # relaxed one): pulling to the relaxed posture would move the arm during the initial hold, and that
    # motion starts the ball swinging before the movement does.
    return solver.follow(times, path, q_start, q_start, output_period=COMMAND_PERIOD), times, path


def perform_trial(label: int, nominal: styles.StyleParams, seed_seq: np.random.SeedSequence,
                  config: GeneratorConfig = GeneratorConfig()) -> tuple[Trial | None, Attempts]:
    """Performs one trial slot: attempts until a trial is caught in the Drake world or the budget runs out.

    Args:
        label: style 0..8.
        nominal: the style's nominal via-points.
        seed_seq: the slot's seed (all its randomness flows from it).
        config: generator settings.

    Returns:
        (the accepted Trial or None, the attempt counts).
    """
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed_seq)
    counts = Attempts()
    sim_config = config.sim_config or sim.BaleroConfig()
    record_config = sim_config.replace(stop_after_catch=None)
    for attempt in range(config.max_attempts):
        counts.intents += 1
        intent = variability.sample_intent(nominal, rng, config.variability)
        params, rinfo = variability.replan_catch(
            intent, geometry=config.geometry, workspace=config.workspace, model=config.variability,
            n_replanned=replanned_count(label), popsize=config.replan_popsize,
            generations=config.replan_generations, rng=rng, n_alternatives=config.alternatives)
        counts.forward_rollouts += rinfo["rollouts"]
        if not rinfo["predicted_catch"]:
            counts.replan_failed += 1
            continue
        # Execute the predicted catches in the world, best first, until one is caught.
        caught, executed = False, False
        for params in rinfo["alternatives"]:
            try:
                plan, _, _ = plan_commanded(params, intent, config.variability)
            except RuntimeError:
                continue
            catch_at = HOLD_BEFORE + params.rest + params.durations.sum()
            near_catch = np.abs(plan.times - catch_at) < 0.3
            if not plan.feasible() or plan.tilt[near_catch].max() > MAX_CATCH_TILT:
                continue
            commanded = (plan.times, plan.q)
            counts.drake_episodes += 1
            executed = True
            if sim.simulate_episode(commanded, config=sim_config, correction=False).caught:
                caught = True
                break
        if not caught:
            if executed:
                counts.sim_missed += 1
            else:
                counts.ik_failed += 1
            continue
        counts.drake_episodes += 1
        full = sim.simulate_episode(commanded, config=record_config, correction=False, record=True,
                                    duration=EPISODE_LENGTH)
        tr = full.trajectories
        try:
            if not full.caught:
                raise ValueError("the recording run did not catch")
            rec = recording.record(tr.times, tr.q, tr.p_cup, tr.p_ball, rng, full.catch_time)
        except ValueError:
            counts.record_failed += 1
            continue
        counts.accepted += 1
        counts.seconds = time.perf_counter() - t0
        vel = np.gradient(tr.p_cup, tr.times, axis=0)
        acc = np.gradient(vel, tr.times, axis=0)
        meta = {
            "seed": int(seed_seq.generate_state(1)[0]), "window_start": rec.window_start,
            "onset_time": rec.onset_time, "preroll": rec.preroll, "catch_time": full.catch_time,
            "noise_deg": rec.noise_deg, "tempo": intent.tempo, "amplitude_gain": intent.gains,
            "start_offset": intent.start_offset, "posture_offset": intent.posture_offset,
            "movement_duration": params.duration, "attempts": attempt + 1,
            "replan_rollouts": rinfo["rollouts"], "min_ball_cup_distance": full.min_ball_cup_distance,
            "max_tracking_error": full.max_tracking_error, "max_torque": full.max_torque,
            "torque_saturated": bool(full.torque_saturated.any()), "peak_cup_speed": float(
                np.linalg.norm(vel, axis=1).max()), "peak_cup_acceleration": float(np.linalg.norm(acc, axis=1).max()),
            "via_points": np.concatenate([[params.rest], params.to_vector()]),
        }
        return Trial(label=label, recording=rec, commanded=commanded, catch_time=full.catch_time,
                     seed=meta["seed"], attempts=attempt + 1, stats=dataclasses.asdict(counts), meta=meta), counts
    counts.seconds = time.perf_counter() - t0
    return None, counts


def _slot(args):
    index, label, nominal_json, seed_seq, config = args
    nominal = styles.StyleParams.from_json(nominal_json)
    trial, counts = perform_trial(label, nominal, seed_seq, config)
    return index, label, trial, counts


def generate(n: int = 124, *, seed: int = 0, counts: tuple[int, ...] | None = None,
             nominals: dict[int, styles.StyleParams] | None = None, jobs: int = 1,
             config: GeneratorConfig | None = None, progress: bool = True,
             labels: list[int] | None = None, checkpoint: str | None = None) -> tuple[Demonstrations, dict]:
    """Generates a demonstrations dataset.

    Args:
        n: number of trial slots, default 124.
        seed: master seed; the same seed gives the same dataset whatever ``jobs`` is.
        counts: trials per style (9 ints summing to n); default ``DEFAULT_COUNTS`` scaled to n.
        nominals: label -> nominal; default the shipped ``nominals.json``.
        jobs: worker processes, default 1 (inside ``joblib.parallel_config``, e.g. a Dask cluster, the active
            backend's workers instead: :mod:`balero.parallel`).
        config: generator settings; default ``GeneratorConfig`` with balero.sim's cup geometry.
        progress: show a tqdm progress bar.
        labels: generate only these styles (the others get 0 trials).
        checkpoint: if given, the trials accepted so far are saved there (atomically) every 10 finished slots,
            so a long run that is interrupted leaves a usable partial dataset.

    Returns:
        (dataset, report) where the report holds per-style attempt counts, acceptance rates and timings.

    Raises:
        ValueError: on inconsistent counts, or if no trial was accepted.
    """
    config = config or GeneratorConfig()
    nominals = nominals or styles.load_nominals()[0]
    counts = _resolve_counts(n, counts, labels)
    # Trials in a seeded random order of styles, as a presenter choosing freely would give them (and so a
    # learner cannot lean on the order); each slot has its own child seed.
    master = np.random.SeedSequence(seed)
    order_seed, slot_seed = master.spawn(2)
    slot_labels = np.random.default_rng(order_seed).permutation(np.repeat(np.arange(styles.N_STYLES), counts))
    seeds = slot_seed.spawn(len(slot_labels))
    tasks = [(i, int(k), nominals[int(k)].to_json(), seeds[i], config) for i, k in enumerate(slot_labels)]
    results = {}
    t0 = time.perf_counter()

    def save_checkpoint():
        if checkpoint is None or len(results) % 10:
            return
        done = [results[i][1] for i in sorted(results) if results[i][1] is not None]
        if done:
            from balero.demos import dataset

            dataset.save(_assemble(done, seed, config, _report(results, time.perf_counter() - t0, jobs)),
                          checkpoint)

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(tasks), desc="demonstrations", unit="trial")
    try:
        for _, (index, label, trial, c) in imap(_slot, tasks, jobs):  # as each slot finishes
            results[index] = (label, trial, c)
            _tick(bar, results)
            save_checkpoint()
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    report = _report(results, wall, jobs)
    trials = [results[i][1] for i in sorted(results) if results[i][1] is not None]
    if not trials:
        raise ValueError("no trial was accepted")
    return _assemble(trials, seed, config, report), report


def _tick(bar, results):
    if bar is None:
        return
    accepted = sum(r[1] is not None for r in results.values())
    attempts = sum(r[2].intents for r in results.values())
    bar.update(1)
    bar.set_postfix(accepted=accepted, attempts=attempts)


def _resolve_counts(n, counts, labels) -> np.ndarray:
    if counts is None:
        base = np.asarray(DEFAULT_COUNTS, float)
        if labels is not None:
            base = np.where(np.isin(np.arange(styles.N_STYLES), labels), base, 0.0)
        raw = base / base.sum() * n
        counts = np.floor(raw).astype(int)
        counts[np.argsort(raw - counts)[::-1][: n - counts.sum()]] += 1
    counts = np.asarray(counts, dtype=int)
    if counts.shape != (styles.N_STYLES,) or counts.min() < 0 or counts.sum() != n:
        raise ValueError(f"counts must be {styles.N_STYLES} non-negative ints summing to n={n}, got {counts}")
    return counts


def _report(results: dict, wall: float, jobs: int) -> dict:
    per_style = {}
    for k in range(styles.N_STYLES):
        rows = [r for r in results.values() if r[0] == k]
        if not rows:
            continue
        c = [r[2] for r in rows]
        tot = {f.name: sum(getattr(x, f.name) for x in c) for f in dataclasses.fields(Attempts)}
        tot["slots"] = len(rows)
        tot["acceptance_rate"] = tot["accepted"] / max(tot["intents"], 1)
        tot["drake_acceptance_rate"] = tot["accepted"] / max(tot["sim_missed"] + tot["accepted"], 1)
        tot["seconds_per_accepted"] = tot["seconds"] / max(tot["accepted"], 1)
        per_style[styles.STYLE_NAMES[k]] = tot
    accepted = sum(v["accepted"] for v in per_style.values())
    cpu = sum(v["seconds"] for v in per_style.values())
    return {"per_style": per_style, "accepted": accepted, "slots": len(results), "wall_seconds": wall,
            "jobs": jobs, "worker_seconds": cpu, "wall_seconds_per_accepted": wall / max(accepted, 1),
            "worker_seconds_per_accepted": cpu / max(accepted, 1)}


def _assemble(trials: list[Trial], seed: int, config: GeneratorConfig, report: dict) -> Demonstrations:
    meta_keys = trials[0].meta.keys()
    metadata = {}
    for key in meta_keys:
        values = [t.meta[key] for t in trials]
        if key == "via_points":
            width = max(len(v) for v in values)
            values = [np.pad(np.asarray(v, float), (0, width - len(v)), constant_values=np.nan) for v in values]
        metadata[key] = np.asarray(values)
    info = {"generator": "balero.demos.generate", "seed": seed, "report": report,
            "config": {"variability": dataclasses.asdict(config.variability),
                       "workspace": dataclasses.asdict(config.workspace),
                       "geometry": dataclasses.asdict(config.geometry), "max_attempts": config.max_attempts,
                       "replan_generations": config.replan_generations,
                       "replan_popsize": config.replan_popsize},
            "cut_rule": CUT_RULE,
            "sensor": {"noise_deg_range": recording.NOISE_DEG_RANGE, "savgol_window": recording.SAVGOL_WINDOW,
                       "savgol_order": recording.SAVGOL_ORDER}}
    return Demonstrations(
        sequences=[t.recording.sequence for t in trials], labels=[t.label for t in trials],
        style_names=list(styles.STYLE_NAMES), sample_rate=recording.SAMPLE_RATE,
        cup_paths=[t.recording.cup_path for t in trials], ball_paths=[t.recording.ball_path for t in trials],
        commanded=[t.commanded for t in trials], metadata=metadata, info=info)


def recut(data: Demonstrations) -> Demonstrations:
    """Applies the current cut rule (``recording.cut_window``) to trials cut by an earlier, wider rule.

    Balero's first dataset kept a 3.0 s window from a random 0.10-0.30 s pre-roll before the onset. Since that
    window holds the whole of the current one (the pre-roll was never under ``recording.PREROLL`` and every
    catch is at least ``recording.TAIL`` before its end) and the velocities were estimated over the whole
    episode before cutting, re-cutting gives exactly what recording the same trials under the current rule
    gives. The commanded trajectories, labels and metadata are unchanged except ``window_start`` and
    ``preroll``.

    Raises:
        ValueError: if a trial's window does not hold the current rule's window.
    """
    sequences, cups, balls, starts, prerolls = [], [], [], [], []
    meta = data.metadata
    for n in range(len(data)):
        frame_times = data.times(n)
        start, stop = recording.cut_window(frame_times, float(meta["onset_time"][n]), float(meta["catch_time"][n]))
        if start < 0 or stop > len(frame_times) or abs(frame_times[start] - (meta["onset_time"][n]
                                                                            - recording.PREROLL)) > 1e-6:
            raise ValueError(f"trial {n}'s recording does not hold the window of the current cut rule")
        sequences.append(data.sequences[n][start:stop])
        cups.append(data.cup_paths[n][start:stop])
        balls.append(data.ball_paths[n][start:stop])
        starts.append(frame_times[start])
        prerolls.append(meta["onset_time"][n] - frame_times[start])
    metadata = {**meta, "window_start": np.asarray(starts), "preroll": np.asarray(prerolls)}
    info = {**data.info, "cut_rule": CUT_RULE,
            "recut": f"re-cut by balero.demos.generate.recut from: {data.info.get('cut_rule', _FIRST_CUT_RULE)}"}
    return Demonstrations(sequences=sequences, labels=data.labels, style_names=data.style_names,
                          sample_rate=data.sample_rate, cup_paths=cups, ball_paths=balls, commanded=data.commanded,
                          metadata=metadata, info=info)


_FIRST_CUT_RULE = ("onset (first frame with an estimated joint speed > 0.3 rad/s) minus a pre-roll ~ U(0.10, 0.30) s, "
                   "then 3.0 s (600 frames)")
