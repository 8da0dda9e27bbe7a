"""The nominal search: the style boxes and the Drake-world stage."""

import numpy as np
import pytest

from balero.demos import search, styles


def test_c3_box_keeps_the_loop_sideways_and_c9_level():
    nominals, _ = styles.load_nominals()
    lo, hi = search.style_bounds(2, nominals[2])
    x = np.arange(lo.size) % 4 == 1
    assert np.all(lo[x] == -search.C3_MAX_FORWARD) and np.all(hi[x] == search.C3_MAX_FORWARD)
    lo9, hi9 = search.style_bounds(8, nominals[8])
    z = np.arange(lo9.size) % 4 == 3
    np.testing.assert_allclose(hi9[z] - lo9[z], 0.06)


def test_drake_cost_rewards_a_catch_and_measures_a_miss():
    nominals, _ = styles.load_nominals()
    cost, rate = search.drake_cost(nominals[0], [])
    assert (cost, rate) == (-1.0, 1.0)  # the shipped C1 nominal catches in the Drake world
    # Half the catch's timing: the ball is nowhere near the cup at the catch.
    rushed = styles.StyleParams(durations=nominals[0].durations * 0.5, offsets=nominals[0].offsets)
    cost, rate = search.drake_cost(rushed, [])
    assert rate == 0.0 and cost > 0.02


@pytest.mark.slow
def test_refine_in_drake_keeps_or_improves_a_catching_nominal():
    nominals, _ = styles.load_nominals()
    nominal, info = search.refine_in_drake(0, nominals[0], generations=1, popsize=3, n_perturb=0, random_state=0)
    assert info["drake_cost"] <= 0.0 and info["episodes"] > 0
    assert search.check_in_drake(nominal)["caught"]
