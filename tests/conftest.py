"""Fixtures shared by the conditioning and the re-planning tests."""

import numpy as np
import pytest


@pytest.fixture(scope="session")
def catch_model():
    """A one-template model of scripted catches with varied launch speed and return time (H = 6)."""
    from balero.learn import BayesianLGSSMMixture
    from balero.sim import scripted_catch

    sequences = []
    for speed, back in [(3.7, 0.68), (3.8, 0.70), (3.9, 0.71), (3.8, 0.69), (3.75, 0.70)]:
        t, q = scripted_catch(launch_speed=speed, return_time=back)
        sequences.append(np.hstack([q, np.gradient(q, t, axis=0)]))
    model = BayesianLGSSMMixture(n_components=1, hidden_dim=6, max_iter=30, random_state=0, verbose=0)
    return model.fit(sequences)
