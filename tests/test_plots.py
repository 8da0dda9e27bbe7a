"""Each figure function writes a real PNG with the content it was given."""

import numpy as np
import matplotlib.image as mpimg

from balero import plots


def _is_png_with_ink(path):
    img = mpimg.imread(path)
    return img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100 and img[..., :3].std() > 0.01


def test_all_figures_render(tmp_path):
    rng = np.random.default_rng(0)
    paths = [np.cumsum(rng.normal(scale=0.01, size=(50, 3)), axis=0) for _ in range(6)]
    templates = np.array([0, 0, 1, 1, 2, 2])
    files = [
        plots.plot_template_cup_paths(paths, templates, tmp_path / "cup.png"),
        plots.plot_recorded_vs_generated([rng.normal(size=(40, 4))] * 2, [rng.normal(size=(40, 4))], 200.0,
                                         tmp_path / "rvg.png", dim_names=["a", "b", "c", "d"]),
        plots.plot_catch_rates([0.9, 0.5], [0.6, 0.1], tmp_path / "catch.png"),
        plots.plot_lower_bound(np.cumsum(rng.random(30)), tmp_path / "lb.png",
                               restarts=[{"n_components": 20, "lower_bound": 1.0, "n_templates": 3},
                                         {"n_components": 30, "lower_bound": 2.0, "selection_bound": 1.5,
                                          "n_templates": 4}], phase_switches=[20]),
        plots.plot_confusion(np.array([[3, 0], [1, 4]]), tmp_path / "conf.png", style_names=["s0", "s1"]),
    ]
    for f in files:
        assert f.exists() and _is_png_with_ink(f), f
    assert not list(tmp_path.glob(".*"))  # no temp files left behind


def test_the_merge_tree_draws_as_a_dendrogram_coloured_by_template(tmp_path):
    from types import SimpleNamespace

    from balero.learn.templates import cut_at, identity_tree, merge_tree

    rng = np.random.default_rng(0)
    labels = np.repeat(np.arange(4), 5)
    L = -np.abs(rng.normal(size=(20, 4))) * 100 - 1000 * (labels[:, None] // 2 != np.arange(4)[None] // 2)
    shapes = (labels // 2)[:, None] * 3.0 + rng.normal(size=(20, 30))
    tree = merge_tree(L, np.full(20, 50), 2, np.full(4, 0.25), labels, shapes)
    model = SimpleNamespace(template_tree_=tree, template_of_=cut_at(tree, 2), n_templates_=2)
    assert _is_png_with_ink(plots.plot_template_tree(model, tmp_path / "tree.png"))
    flat = SimpleNamespace(template_tree_=identity_tree(3), template_of_=np.arange(3), n_templates_=3)
    assert plots.plot_template_tree(flat, tmp_path / "none.png").exists()
