"""On-disk format of a fitted :class:`~balero.learn.BayesianLGSSMMixture` (version 4; versions 1 to 3 are read too).

One ``.npz`` (zip) file, written atomically (temporary file in the same folder, fsync, ``os.replace``):

- ``__metadata__``: uint8 bytes of a UTF-8 JSON object with ``format`` (``"balero.learn.BayesianLGSSMMixture"``),
  ``version`` (3), ``params`` (the constructor arguments; a Generator ``random_state`` is stored as null),
  ``fitted`` (scalars and lists: ``gamma_``, ``K0_``, ``lower_bound_``, ``lower_bounds_``, ``n_iter_``,
  ``converged_``, ``n_templates_``, ``restarts_``, ``bound_decreases_``) and ``arrays`` (for every array: shape,
  dtype and SHA-256 of its bytes).
- ``post.<field>`` for every field of :class:`~balero.learn.parameters.ParameterPosterior`, ``hyper.<field>`` for
  :class:`~balero.learn.parameters.Hyperparameters`, and ``mean_``, ``scale_``, ``weights_``,
  ``responsibilities_``, ``n_timesteps_``, ``active_components_``. Arrays are in standardised units, components
  in the fitted (weight-sorted) order.
- Version 2 adds ``duration_law_``: (K, 4) columns m, kappa, a, b of each template's log-duration law
  (:class:`~balero.learn.phase.DurationLaw`), (0, 4) for time-indexed templates. A version-1 file is a
  time-indexed model with the full likelihood (the parameters ``time_base``, ``phase_frames`` and
  ``evidence_frames`` did not exist) and loads as one.
- Version 3 adds the parameters ``velocity_columns`` (docs/math.md §15.4), which changes what a phase model's
  velocity columns mean, and ``likelihood_power`` (§15.3). A version-1 or 2 file has neither and loads as it was
  fitted: ``velocity_columns=None``, ``likelihood_power=1``, whatever the defaults are now. An older balero
  refuses a version-3 file by its version rather than misreading it.
- Version 4 adds templates as groups of components (docs/math.md §16): the parameters ``n_templates`` and
  ``template_rule``, the fitted ``n_components_`` (``n_templates_`` now counts templates), and the arrays
  ``template_of_`` (n_components,) and ``template_tree_`` (n_components - 1, 7: the merge tree's linkage and
  separations, :meth:`~balero.learn.templates.MergeTree.as_array`). An older file holds components only and loads
  with each component a template (``template_rule="components"``).
- Version 5 adds the training recordings' shape data (docs/math.md §18.1, the templates' shape laws are built
  from it): ``shape_weights`` (N, V, B), ``shape_log_durations`` (N,), and ``shape_mean``, ``shape_scale``,
  ``shape_rho``, ``shape_var`` (V,). An older file loads without it (``shape_data_ = None``: recognition under
  the shape law needs a refit).

``load`` refuses, with a ``ValueError`` naming the file and the problem, a file that is not a zip, is truncated, fails
a zip CRC or a SHA-256 check, holds a member that is not a plain array (:func:`balero.learn.npzfile.read_npz`),
lacks a field, has another format or version, or whose arrays disagree with each other (shapes: every ``post.*``,
``hyper.*`` and top array against the K components, H hidden and V observed dimensions) or hold NaN or infinity.
"""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np

from balero.atomic import atomic_write
from balero.learn.parameters import Hyperparameters, ParameterPosterior
from balero.learn.npzfile import read_npz
from balero.learn.phase import DurationLaw
from balero.learn.templates import MergeTree, identity_tree

FORMAT_NAME = "balero.learn.BayesianLGSSMMixture"
FORMAT_VERSION = 5
READABLE_VERSIONS = (1, 2, 3, 4, 5)
# the settings a version-1 file was fitted with, for the parameters that came later
_VERSION_1_PARAMS = dict(time_base="time", evidence_frames=None)
_TOP_ARRAYS = ("mean_", "scale_", "weights_", "responsibilities_", "n_timesteps_", "active_components_")
_FITTED_SCALARS = (
    "gamma_",
    "K0_",
    "lower_bound_",
    "lower_bounds_",
    "n_iter_",
    "converged_",
    "n_templates_",
    "n_components_",
    "prune_iterations_",
    "phase_switches_",
    "mu_refined_",
    "selection_bound_",
)


def _jsonable(value):
    if isinstance(value, np.random.Generator):
        return None
    if isinstance(value, (tuple, list, range)):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):  # e.g. init_params given as labels
        return value.tolist()
    return value


def _sha256(arr: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(arr).tobytes()).hexdigest()


def save_mixture(model, path) -> None:
    """Write ``model`` to ``path`` atomically (module docstring).

    Args:
        model: a fitted BayesianLGSSMMixture.
        path: destination file (conventionally ``*.npz``).

    Raises:
        ValueError: if the model is not fitted.
    """
    model._check_fitted()
    arrays = {f"post.{k}": np.asarray(v) for k, v in model.post_._asdict().items()}
    arrays.update({f"hyper.{k}": np.asarray(v) for k, v in model.hyper_._asdict().items()})
    arrays.update({k: np.asarray(getattr(model, k)) for k in _TOP_ARRAYS})
    law = getattr(model, "duration_law_", None)
    arrays["duration_law_"] = np.zeros((0, 4)) if law is None else law.as_array()
    arrays["template_of_"] = np.asarray(model.template_of_, dtype=np.int64)
    arrays["template_tree_"] = model.template_tree_.as_array()
    shape = getattr(model, "shape_data_", None)
    if shape is not None:
        arrays.update({k: np.asarray(v, dtype=float) for k, v in shape.as_arrays().items()})
    meta = dict(
        format=FORMAT_NAME,
        version=FORMAT_VERSION,
        params=_jsonable(model.get_params()),
        fitted={k: _jsonable(getattr(model, k)) for k in _FITTED_SCALARS}
        | dict(
            restarts_=_jsonable(getattr(model, "restarts_", [])), bound_decreases_=_jsonable(model.bound_decreases_),
            bound_terms_=_jsonable(getattr(model, "bound_terms_", None)),
        ),
        arrays={k: dict(shape=list(v.shape), dtype=str(v.dtype), sha256=_sha256(v)) for k, v in arrays.items()},
    )
    arrays["__metadata__"] = np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8)
    with atomic_write(path, fsync=True) as fh:
        np.savez(fh, **arrays)


def load_mixture(cls, path, *, data=None):
    """Read a model written by :func:`save_mixture`.

    Args:
        cls: the estimator class.
        path: the file.
        data: the file's bytes, already read (``balero.library`` reads a library's two files through one
            snapshot of its folder); ``path`` then only names the file in messages.

    Returns:
        The fitted estimator.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: naming the file (and the field): corrupt, truncated, of another format or version, or arrays
            that disagree with each other or hold NaN or infinity.
    """
    path = os.fspath(path)
    if data is None and not os.path.exists(path):
        raise FileNotFoundError(f"no model file at {path}")
    try:
        npz = read_npz(path if data is None else data, name=path)
    except ValueError as err:
        raise ValueError(f"{path} is not a readable balero model file (corrupt or truncated): "
                         f"{str(err).removeprefix(path).lstrip(',: ')}") from None
    if "__metadata__" not in npz:
        raise ValueError(f"{path} is not a balero model file (no __metadata__ entry)")
    try:
        meta = json.loads(npz["__metadata__"].tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, ValueError) as err:
        raise ValueError(f"{path} is not a readable balero model file (corrupt or truncated): {err}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        raise ValueError(f"{path} is not a {FORMAT_NAME} file (format "
                         f"{meta.get('format') if isinstance(meta, dict) else meta!r:.80})")
    if meta.get("version") not in READABLE_VERSIONS:
        raise ValueError(
            f"{path} has format version {meta.get('version')!r}; this balero reads versions "
            f"{', '.join(map(str, READABLE_VERSIONS))}"
        )
    if not isinstance(meta.get("arrays"), dict) or not isinstance(meta.get("params"), dict) or \
            not isinstance(meta.get("fitted"), dict):
        raise ValueError(f"{path} is corrupt: its metadata lacks 'arrays', 'params' or 'fitted'")
    arrays = {}
    for name, info in meta["arrays"].items():
        if name not in npz:
            raise ValueError(f"{path} is missing the array {name!r}")
        arr = npz[name]
        if not isinstance(info, dict) or list(arr.shape) != info.get("shape") or _sha256(arr) != info.get("sha256"):
            raise ValueError(f"{path}: array {name!r} does not match its checksum (corrupt file)")
        arrays[name] = arr
    _check_arrays(path, meta, arrays)
    try:
        params = dict(meta["params"])
        if meta["version"] == 1:
            params.update(_VERSION_1_PARAMS)
        if meta["version"] < 3:  # fitted before likelihood_power existed: with the full likelihood
            params.setdefault("likelihood_power", 1.0)
        if meta["version"] < 4:  # fitted before templates were groups: every component is a template
            params.update(n_templates=None, template_rule="components")
        # fitted before hold_assignments existed: q(z) was updated from the first round
        params.setdefault("hold_assignments", 0)
        model = cls(**params)
        model.post_ = ParameterPosterior(**{f: arrays[f"post.{f}"] for f in ParameterPosterior._fields})
        model.hyper_ = Hyperparameters(**{f: arrays[f"hyper.{f}"] for f in Hyperparameters._fields})
        for name in _TOP_ARRAYS:
            setattr(model, name, arrays[name])
        model.bound_terms_ = None  # files written before bound_terms_ existed lack it
        law = arrays.get("duration_law_")
        model.duration_law_ = None if law is None or law.shape[0] == 0 else DurationLaw.from_array(law)
        for name, value in meta["fitted"].items():
            setattr(model, name, value)
        _load_templates(model, meta["version"], arrays, path)
        model.shape_data_ = _load_shape_data(meta["version"], arrays, path, model)
    except (KeyError, TypeError) as err:
        raise ValueError(f"{path} lacks a field of format version {FORMAT_VERSION}: {err}") from None
    return model


def _load_shape_data(version, arrays, path, model):
    """The training recordings' shape data (version 5), checked against the model; None for older files."""
    from balero.learn.shape_law import ShapeData

    if version < 5:
        return None
    names = ("shape_weights", "shape_log_durations", "shape_mean", "shape_scale", "shape_rho", "shape_var")
    missing = [n for n in names if n not in arrays]
    if len(missing) == len(names):  # saved from a model that had none (itself loaded from an older file)
        return None
    if missing:
        raise ValueError(f"{path} lacks a field of format version {FORMAT_VERSION}: array {missing[0]!r}")
    data = ShapeData.from_arrays(arrays)
    N, V = model.responsibilities_.shape[0], model.mean_.size
    if data.weights.ndim != 3 or data.weights.shape[:2] != (N, V) or data.weights.shape[2] < 2 or any(
            a.shape != (V,) for a in (data.mean, data.scale, data.rho, data.var)) or data.log_durations.shape != (N,):
        raise ValueError(f"{path}: the shape data's arrays do not match {N} training recordings of {V} columns "
                         "(corrupt file)")
    if not all(np.all(np.isfinite(a)) for a in data) or np.any(data.scale <= 0) or np.any(data.var <= 0) \
            or np.any(np.abs(data.rho) >= 1):
        raise ValueError(f"{path}: the shape data holds NaN, infinity, a scale or variance <= 0 or an AR(1) "
                         "coefficient outside (-1, 1) (corrupt file)")
    return data


def _load_templates(model, version, arrays, path):
    """Set the templates (docs/math.md §16) of a loaded model: from its merge tree (version 4), or each component a
    template (older files, which hold only components and count them as ``n_templates_``). The stored template of
    each component must be the tree's cut: otherwise the file is refused."""
    if version < 4:
        model.n_components_ = int(model.n_templates_)
        model.template_tree_ = identity_tree(model.n_components_)
        model._set_templates(model.n_components_)
        return
    n = model.n_templates_
    if not isinstance(n, int) or isinstance(n, bool):
        raise ValueError(f"{path}: n_templates_ is {n!r}, not an integer (corrupt file)")
    tree = MergeTree.from_array(arrays["template_tree_"])
    if tree.n_components != int(model.n_components_) or not 1 <= int(model.n_templates_) <= tree.n_components:
        raise ValueError(f"{path} is inconsistent: a merge tree over {tree.n_components} components for "
                         f"{model.n_components_} components and {model.n_templates_} templates")
    model.template_tree_ = tree
    model._set_templates(int(model.n_templates_))
    if not np.array_equal(model.template_of_, arrays["template_of_"]):
        raise ValueError(f"{path} is inconsistent: 'template_of_' is not the merge tree's cut into "
                         f"{model.n_templates_} templates")


# every array's shape in the letters K (components), H (hidden), V (observed), N (training sequences), T (frames)
_SHAPES = {
    "post.A": "KHH", "post.A_cov": "KHHH", "post.A_logdet": "KH", "post.a_H": "KH", "post.b_H": "KH",
    "post.B": "KVH", "post.B_cov": "KHH", "post.B_logdet": "K", "post.a_V": "KV", "post.b_V": "KV",
    "post.m1": "KH", "post.kappa": "K", "post.a_1": "KH", "post.b_1": "KH",
    "hyper.alpha": "KHH", "hyper.beta": "KH", "hyper.omega": "K", "hyper.mu": "KTH", "hyper.mu_var": "KTH",
    "hyper.mu_precision": "K",
    "mean_": "V", "scale_": "V", "weights_": "K", "responsibilities_": "NK", "n_timesteps_": "K",
    "active_components_": "K",
}


def _check_arrays(path, meta, arrays) -> None:
    """Refuse arrays that disagree with each other or with the metadata (shapes), or hold NaN or infinity.

    A file whose arrays were edited and their checksums recomputed passes the checksums; this catches what
    would otherwise fail deep inside inference.
    """
    missing = [name for name in _SHAPES if name not in arrays]
    if missing:
        raise ValueError(f"{path} lacks a field of format version {FORMAT_VERSION}: array {missing[0]!r}")
    for name, letters in _SHAPES.items():
        arr = arrays[name]
        if arr.dtype.kind not in "biuf":
            raise ValueError(f"{path}: array {name!r} has dtype {arr.dtype}, not numbers (corrupt file)")
        if arr.ndim != len(letters):
            raise ValueError(f"{path}: array {name!r} has shape {arr.shape}, expected {len(letters)} dimensions "
                             f"({', '.join(letters)}) (corrupt file)")
    votes = {}  # letter -> {size: arrays giving it}; the size most arrays agree on is the model's
    for name, letters in _SHAPES.items():
        for letter, size in zip(letters, arrays[name].shape):
            votes.setdefault(letter, {}).setdefault(size, []).append(name)
    sizes = {letter: max(by_size, key=lambda n: len(by_size[n])) for letter, by_size in votes.items()}
    for name, letters in _SHAPES.items():
        for letter, size in zip(letters, arrays[name].shape):
            if size != sizes[letter]:
                other = votes[letter][sizes[letter]][0]
                raise ValueError(f"{path}: array {name!r} has shape {arrays[name].shape}, which disagrees with the "
                                 f"other arrays ({letter} = {sizes[letter]}, as in {other!r} {arrays[other].shape}) "
                                 "(corrupt file)")
        if arrays[name].dtype.kind == "f" and not np.all(np.isfinite(arrays[name])):
            raise ValueError(f"{path}: array {name!r} holds NaN or infinity (corrupt file)")
    K, H = sizes["K"], sizes["H"]
    if K < 1 or H < 1 or sizes["V"] < 1:
        raise ValueError(f"{path}: arrays with no components, hidden or observed dimensions (corrupt file)")
    law = arrays.get("duration_law_")
    if law is not None and (law.ndim != 2 or law.shape[1] != 4 or law.shape[0] not in (0, K)
                            or law.dtype.kind != "f" or not np.all(np.isfinite(law))):
        raise ValueError(f"{path}: array 'duration_law_' has shape {law.shape}, expected ({K}, 4) or (0, 4), "
                         "finite (corrupt file)")
    weights = arrays["weights_"]
    if weights.dtype.kind != "f" or np.any(weights <= 0) or abs(float(weights.sum()) - 1.0) > 1e-6:
        raise ValueError(f"{path}: array 'weights_' must hold positive mixture weights summing to 1, got dtype "
                         f"{weights.dtype} and sum {float(weights.sum()):.6g} (corrupt file)")
    fitted, params = meta["fitted"], meta["params"]
    # K counts components; before version 4 every component was a template and n_templates_ counted them
    count_name = "n_components_" if meta["version"] >= 4 else "n_templates_"
    n_components = fitted.get(count_name)
    if not isinstance(n_components, int) or isinstance(n_components, bool) or n_components != K:
        raise ValueError(f"{path}: {count_name} is {n_components!r}, but the arrays hold {K} components (corrupt "
                         "file)")
    if meta["version"] >= 4:
        of, tree = arrays.get("template_of_"), arrays.get("template_tree_")
        if of is None or tree is None:
            raise ValueError(f"{path} lacks a field of format version {FORMAT_VERSION}: the templates' arrays")
        if of.shape != (K,) or of.dtype.kind not in "iu":
            raise ValueError(f"{path}: array 'template_of_' has shape {of.shape} and dtype {of.dtype}, expected "
                             f"({K},) integers (corrupt file)")
        if tree.shape != (K - 1, 7) or tree.dtype.kind != "f" or np.any(np.isnan(tree)):
            raise ValueError(f"{path}: array 'template_tree_' has shape {tree.shape}, expected ({K - 1}, 7) without "
                             "NaN (corrupt file)")
    hidden_dim = params.get("hidden_dim")
    if hidden_dim is not None and hidden_dim != H:
        raise ValueError(f"{path}: hidden_dim is {hidden_dim!r}, but the arrays have {H} hidden dimensions "
                         "(corrupt file)")
