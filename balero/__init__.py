"""balero: motion template libraries from demonstrations, executed in Drake.

Subpackages:
    balero.learn  the standalone VB Dirichlet mixture of Bayesian LGSSMs (numpy + scipy only)
    balero.sim    the Drake Balero world: scene, LeafSystems, diagram, Meshcat helpers
    balero.demos  the simulated presenter that records demonstrations
"""

__version__ = "0.1.0"
