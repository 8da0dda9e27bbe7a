"""CMA-ES (the ``cma`` package) seeded without touching NumPy's global random state.

``cma.CMAEvolutionStrategy(..., {"seed": s})`` calls ``np.random.seed(s)`` and then draws its candidates from the
global ``np.random.randn``: it reseeds the caller's global generator as a side effect, and two searches run side
by side draw from one stream, so each one's result depends on the other's. :func:`cma_options` gives every
search its own ``np.random.RandomState(s)`` instead. The legacy global generator is a ``RandomState`` too, so
a search seeded this way draws exactly the numbers that ``{"seed": s}`` gave it: results stay what they were.
"""

from __future__ import annotations

import numpy as np


def cma_options(seed: int, **options) -> dict:
    """CMA-ES options that draw from a private ``RandomState(seed)``; other options pass through.

    Args:
        seed: the search's seed, an int in [1, 2**32 - 1] (as cma's own ``seed`` option).
        **options: further ``cma`` options (``popsize``, ``maxiter``, ...).

    Returns:
        The options dict for ``cma.CMAEvolutionStrategy``.
    """
    if "randn" in options:
        raise ValueError("cma_options sets 'randn' (and 'seed') itself")
    stream = np.random.RandomState(int(seed))
    # seed NaN: cma neither reseeds the global generator nor warns that its seed goes unused
    return {**options, "randn": stream.randn, "seed": float("nan")}
