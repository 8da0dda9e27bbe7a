"""balero.cma_seeding: CMA-ES with a private random stream, drawing what cma's own seeding drew."""

import cma
import numpy as np
import pytest

from balero.cma_seeding import cma_options


def _run(options, generations=4, x0=(0.3, -0.2, 0.5, 0.1)):
    es = cma.CMAEvolutionStrategy(list(x0), 0.4, options)
    asked = []
    for _ in range(generations):
        X = np.asarray(es.ask())
        asked.append(X)
        es.tell(list(X), np.sum(X ** 2, axis=1).tolist())
    return np.stack(asked)


def test_draws_what_cmas_own_seed_drew():
    """The shipped nominals and dataset were searched with {"seed": s}: the private stream must not change them."""
    own = _run({"seed": 1234, "popsize": 6, "verbose": -9})
    private = _run(cma_options(1234, popsize=6, verbose=-9))
    np.testing.assert_array_equal(private, own)
    assert not np.array_equal(_run(cma_options(1235, popsize=6, verbose=-9)), own)


def test_leaves_the_global_generator_alone():
    np.random.seed(99)
    before = np.random.get_state()[1].copy()
    _run(cma_options(7, popsize=6, verbose=-9))
    np.testing.assert_array_equal(np.random.get_state()[1], before)


def test_interleaved_searches_equal_searches_alone():
    alone = [_run(cma_options(s, popsize=5, verbose=-9), generations=3) for s in (1, 2)]
    a = cma.CMAEvolutionStrategy([0.3, -0.2, 0.5, 0.1], 0.4, cma_options(1, popsize=5, verbose=-9))
    b = cma.CMAEvolutionStrategy([0.3, -0.2, 0.5, 0.1], 0.4, cma_options(2, popsize=5, verbose=-9))
    together = [[], []]
    for _ in range(3):
        for es, out in zip((a, b), together):
            X = np.asarray(es.ask())
            out.append(X)
            es.tell(list(X), np.sum(X ** 2, axis=1).tolist())
    for got, want in zip(together, alone):
        np.testing.assert_array_equal(np.stack(got), want)


def test_refuses_to_be_given_its_own_options():
    with pytest.raises(ValueError, match="sets 'randn'"):
        cma_options(1, randn=np.random.randn)
