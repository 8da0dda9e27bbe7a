"""Which part of a template's sampling noise makes its generated movements miss? (a study side run)

For each chosen template of a learned library, draws movements with the noise sources of docs/math.md §10 switched on
and off, executes each on the arm with the Jacobian-transpose correction (after the study's 0.5 s hold), and
prints how many catch and the median closest distance of the ball centre to the cup's inner bottom centre
(where a caught ball rests; the opening is 7.5 cm above it):

- the paper's generation (h_1, eta^h and eta^v sampled);
- without the observation noise eta^v (``sample(observation_noise=False)``);
- only the initial-state noise (h_1 sampled, eta^h = 0);
- only the state noise (h_1 at its mean, eta^h sampled);
- both halved (standard deviations times 0.5);
- catch-conditioned (``balero.conditioning``: the template's movements searched for a catch predicted by the
  ball's forward model), the study's executed movements.

Usage: python benchmarks/catch_vs_sampling_noise.py LIBRARY --templates 1 2 3 --n 6
(LIBRARY: a saved library, e.g. the ``library/`` of ``balero run --out DIR``.)
"""

import argparse

import numpy as np

from balero.conditioning import sample_catching
from balero.library import TemplateLibrary
from balero.sim import simulate_episode

LEAD_IN = 0.5  # s, as the study (StudyConfig.lead_in)


def draw(model, k, n, rng, initial_scale, state_scale):
    """n movements of template k with the initial-state and state noise standard deviations scaled."""
    p = model.generative_parameters(k)
    A, B, mu = p["A"], p["B"], p["mu"]
    T, H = int(model.n_timesteps_[k]), A.shape[0]
    out = []
    for _ in range(n):
        h = p["m1"] + initial_scale * np.sqrt(p["var_1"]) * rng.standard_normal(H)
        X = [B @ h]
        for t in range(1, T):
            h = A @ h + mu[t] + state_scale * np.sqrt(p["var_H"]) * rng.standard_normal(H)
            X.append(B @ h)
        out.append(np.asarray(X) * p["scale"] + p["mean"])
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("library")
    ap.add_argument("--templates", type=int, nargs="+", default=None, help="default: every template")
    ap.add_argument("--n", type=int, default=6, help="movements per template and variant")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    lib = TemplateLibrary.load(args.library)
    model = lib.model
    templates = args.templates if args.templates is not None else range(lib.n_templates)
    for k in templates:
        variants = {
            "paper (h1, eta^h, eta^v)": lambda rng: list(lib.sample(args.n, component=k, random_state=rng)[0]),
            "no eta^v": lambda rng: list(lib.sample(args.n, component=k, random_state=rng,
                                                    observation_noise=False)[0]),
            "h1 only": lambda rng: draw(model, k, args.n, rng, 1.0, 0.0),
            "eta^h only": lambda rng: draw(model, k, args.n, rng, 0.0, 1.0),
            "both halved": lambda rng: draw(model, k, args.n, rng, 0.5, 0.5),
            "catch-conditioned": lambda rng: [m.movement for m in sample_catching(
                model, k, args.n, random_state=rng, sample_rate=lib.sample_rate)],
        }
        cells = []
        for name, make in variants.items():
            caught, closest = 0, []
            for x in make(np.random.default_rng([args.seed, k])):
                r = simulate_episode((LEAD_IN + np.arange(len(x)) / lib.sample_rate, x), correction=True)
                caught += bool(r.caught)
                closest.append(r.min_ball_cup_distance)
            cells.append(f"{name}: {caught}/{args.n} ({100 * np.nanmedian(closest):.1f} cm)")
        print(f"T{k}: " + "; ".join(cells), flush=True)


if __name__ == "__main__":
    main()
