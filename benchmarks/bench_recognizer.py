"""Speed of the streaming recogniser (``model.recognizer()``, docs/math.md §17; prints figures, not a test).

Sizes (issue 24): K = 10 components, H = 35, V = 14 (the shipped demonstrations' joint angles and velocities). A
short fit on the shipped demonstrations from 10 components gives the model (``--fit-iterations`` rounds; the
number of components that survive is printed; it starts from more components until K survive). Prints, measured in the same run:

- the time of one ``update(frame)`` (one filter step per component plus the posterior over templates), median
  and 95th percentile over every frame of ``--recordings`` recordings, and the rate that allows;
- the batch alternative, ``predict_proba`` of the prefix re-run at every frame, at 25 %, 50 % and 100 % of a
  median-length recording, and its ratio to the streaming update;
- the same update for a phase-indexed model (its own short fit, 48 candidate durations);
- one ``predict_rest(100)`` under every template;
- for the time-indexed model's templates under their shape laws (``law="shape"``, docs/math.md §18; its merge tree
  cut at ``--K`` templates, so that there are K shape laws): a frame's statistics and factors alone
  (``update(frame, posterior=False)``), the posterior when it is read (every tenth frame), the two together at
  every frame (``update(frame)``, what a consumer of the posterior at the recordings' rate pays), the same
  posterior assembled from the prefix's statistics (the batch path; the ratio of the two, measured side by side),
  and ``predict_rest(100)``.

With ``--baseline FILE`` (another version's ``balero/learn/shape_law.py``, e.g. ``git show
REV:balero/learn/shape_law.py > FILE``) it also times a frame with its posterior under that version and under this
one, interleaved frame by frame on the same law and frames, and prints the ratio (the machine's load then weighs on
both alike) and the largest difference between their posteriors.

Usage: ``python benchmarks/bench_recognizer.py [--fit-iterations 3] [--recordings 4] [--baseline FILE]``.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np


def fit(seqs, K, iterations, **kw):
    """A short fit that keeps K components: starts from K, K + 1, ... components until K survive."""
    from balero.learn import BayesianLGSSMMixture

    for K0 in range(K, 3 * K):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = BayesianLGSSMMixture(n_components=K0, hidden_dim=35, max_iter=iterations, mu_refine_iter=0,
                                         init_params="kmeans", random_state=0, **kw).fit(seqs)
        if len(model.weights_) >= K:
            return model
    return model


def update_times(model, seqs, law="lgssm"):
    """(per-frame update times in s, the recogniser after the last recording)."""
    times = []
    for x in seqs:
        rec = model.recognizer(law=law)
        for y in x:
            t0 = time.perf_counter()
            rec.update(y)
            times.append(time.perf_counter() - t0)
    return np.array(times), rec


def batch_time(model, x, repeats=3):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        model.predict_proba([x])
        best = min(best, time.perf_counter() - t0)
    return best


def side_by_side(path, law, seqs):
    """A frame with its posterior under the shape_law module at ``path`` and under this one, interleaved."""
    import importlib.util

    from balero.learn import shape_law as this

    spec = importlib.util.spec_from_file_location("baseline_shape_law", path)
    baseline = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(baseline)
    times, gap = {"baseline": [], "this": []}, 0.0
    for n, x in enumerate(seqs):
        Z = (x - law.mean) / law.scale
        state = {"baseline": baseline.initial_evidence(law), "this": this.initial_evidence(law)}
        order = [("baseline", baseline), ("this", this)]
        for z in Z:
            post = {}
            for name, module in order if n % 2 == 0 else order[::-1]:  # each goes first on every other recording
                t0 = time.perf_counter()
                state[name] = module.add_frame_evidence(law, state[name], z)
                post[name] = module.posterior(law, module.prefix_loglik(law, state[name]))
                times[name].append(time.perf_counter() - t0)
            gap = max(gap, float(np.max(np.abs(post["baseline"] - post["this"]))))
    b, t = np.median(times["baseline"]), np.median(times["this"])
    print(f"  side by side with {path}, a frame with its posterior, interleaved: baseline {1e6 * b:.0f} us, this "
          f"{1e6 * t:.0f} us, ratio {t / b:.3f}; largest difference of the posteriors {gap:.1e}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--fit-iterations", type=int, default=3)
    parser.add_argument("--recordings", type=int, default=4)
    parser.add_argument("--K", type=int, default=10)
    parser.add_argument("--baseline", help="another version's shape_law.py, timed against this one side by side")
    args = parser.parse_args(argv)
    from balero import demos

    data = demos.load_default()
    seqs = list(data.sequences)
    model = fit(seqs, args.K, args.fit_iterations)
    K, H, V = len(model.weights_), model.post_.m1.shape[1], model.mean_.size
    print(f"time-indexed model: K = {K} components, H = {H}, V = {V}")
    t, rec = update_times(model, seqs[: args.recordings])
    med = float(np.median(t))
    print(f"  update(frame): median {1e6 * med:.0f} us, 95th percentile {1e6 * np.percentile(t, 95):.0f} us over "
          f"{t.size} frames: {1.0 / med:.0f} frames/s ({1.0 / med / 200.0:.1f}x the recordings' 200 Hz)")
    x = seqs[int(np.argsort([len(s) for s in seqs])[len(seqs) // 2])]
    for f in (0.25, 0.5, 1.0):
        prefix = x[: int(round(f * len(x)))]
        b = batch_time(model, prefix)
        print(f"  predict_proba of the {len(prefix)}-frame prefix ({f:.0%}), re-run per frame: {1e3 * b:.1f} ms, "
              f"{b / med:.0f}x the streaming update")
    t0 = time.perf_counter()
    rec.predict_rest(100)
    print(f"  predict_rest(100) under all {rec.n_templates} templates: {1e3 * (time.perf_counter() - t0):.1f} ms")

    # the templates' shape laws (docs/math.md §18): a frame's statistics, then the posterior when it is read. The
    # bar's K is the number of templates here (a shape law per template): the tree is cut at K, without refitting
    model.recut(min(args.K, model.n_components_))
    rec = model.recognizer(law="shape")
    law = rec.law
    from balero.learn import shape_law as sl

    frame_t, post_t, batch_t = [], [], []
    for x in seqs[: args.recordings]:
        rec.reset()
        for n, y in enumerate(x):
            t0 = time.perf_counter()
            rec.update(y, posterior=False)
            frame_t.append(time.perf_counter() - t0)
            if n % 10 == 9:
                t0 = time.perf_counter()
                rec.template_posterior()
                post_t.append(time.perf_counter() - t0)
                t0 = time.perf_counter()  # the same posterior assembled from the prefix's statistics alone
                sl.posterior(law, sl.template_loglik(law, rec.state.stats)[0])
                batch_t.append(time.perf_counter() - t0)
    med_f, med_p = float(np.median(frame_t)), float(np.median(post_t))
    print(f"shape laws of the {law.n_templates} templates: B = {law.n_basis} bases, q = {law.U.shape[2]} factors, "
          f"{law.durations.size} candidate durations")
    print(f"  update(frame, posterior=False): median {1e6 * med_f:.0f} us, 95th percentile "
          f"{1e6 * np.percentile(frame_t, 95):.0f} us "
          f"({1.0 / med_f / 200.0:.1f}x the recordings' 200 Hz)")
    print(f"  template_posterior(): median {1e6 * med_p:.0f} us, 95th percentile {1e6 * np.percentile(post_t, 95):.0f}"
          f" us over {len(post_t)} reads (every tenth frame)")
    every_t = []  # the update a 200 Hz consumer of the posterior pays: a frame and its posterior, every frame
    for x in seqs[: args.recordings]:
        rec.reset()
        for y in x:
            t0 = time.perf_counter()
            rec.update(y)
            every_t.append(time.perf_counter() - t0)
    med_e = float(np.median(every_t))
    print(f"  update(frame) with its posterior, at every frame: median {1e6 * med_e:.0f} us, 95th percentile "
          f"{1e6 * np.percentile(every_t, 95):.0f} us over {len(every_t)} frames ({1.0 / med_e:.0f} frames/s, "
          f"{1.0 / med_e / 200.0:.1f}x the recordings' 200 Hz)")
    med_b = float(np.median(batch_t))
    print(f"  the same posterior assembled from the prefix's statistics (the batch path, O(C V B^3) a read): median "
          f"{1e3 * med_b:.1f} ms, {med_b / med_p:.1f}x the streamed read")
    t0 = time.perf_counter()
    rec.predict_rest(100)
    print(f"  predict_rest(100) under all {rec.n_templates} templates: {1e3 * (time.perf_counter() - t0):.1f} ms")
    if args.baseline:
        side_by_side(args.baseline, law, seqs[: args.recordings])

    from balero.learn import LEARNERS

    phase = fit(seqs, args.K, args.fit_iterations, **{**LEARNERS["phase"], "mu_mode": "free"},
                velocity_columns=range(7, 14))
    t, rec = update_times(phase, seqs[: args.recordings])
    med = float(np.median(t))
    print(f"phase-indexed model: K = {len(phase.weights_)} components, {rec.durations.size} candidate durations")
    print(f"  update(frame): median {1e6 * med:.0f} us, 95th percentile {1e6 * np.percentile(t, 95):.0f} us: "
          f"{1.0 / med:.0f} frames/s ({1.0 / med / 200.0:.1f}x 200 Hz)")
    t0 = time.perf_counter()
    rec.predict_rest(100)
    print(f"  predict_rest(100) under all {rec.n_templates} templates: {1e3 * (time.perf_counter() - t0):.1f} ms")


if __name__ == "__main__":
    main()
