"""On-disk format of a fitted :class:`~balero.learn.BayesianLGSSMMixture` (version 3; versions 1 and 2 are read too).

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

``load`` refuses, with a ``ValueError`` naming the file and the problem, a file that is not a zip, is truncated, fails
a zip CRC or a SHA-256 check, holds a member that is not a plain array (:func:`balero.learn.npzfile.read_npz`),
lacks a field, has another format or version, or whose arrays disagree with each other (shapes: every ``post.*``,
``hyper.*`` and top array against the K templates, H hidden and V observed dimensions) or hold NaN or infinity.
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

FORMAT_NAME = "balero.learn.BayesianLGSSMMixture"
FORMAT_VERSION = 3
READABLE_VERSIONS = (1, 2, 3)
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
    except (KeyError, TypeError) as err:
        raise ValueError(f"{path} lacks a field of format version {FORMAT_VERSION}: {err}") from None
    return model


# every array's shape in the letters K (templates), H (hidden), V (observed), N (training sequences), T (frames)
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
        raise ValueError(f"{path}: arrays with no templates, hidden or observed dimensions (corrupt file)")
    law = arrays.get("duration_law_")
    if law is not None and (law.ndim != 2 or law.shape[1] != 4 or law.shape[0] not in (0, K)
                            or law.dtype.kind != "f" or not np.all(np.isfinite(law))):
        raise ValueError(f"{path}: array 'duration_law_' has shape {law.shape}, expected ({K}, 4) or (0, 4), "
                         "finite (corrupt file)")
    fitted, params = meta["fitted"], meta["params"]
    n_templates = fitted.get("n_templates_")
    if not isinstance(n_templates, int) or isinstance(n_templates, bool) or n_templates != K:
        raise ValueError(f"{path}: n_templates_ is {n_templates!r}, but the arrays hold {K} templates (corrupt file)")
    hidden_dim = params.get("hidden_dim")
    if hidden_dim is not None and hidden_dim != H:
        raise ValueError(f"{path}: hidden_dim is {hidden_dim!r}, but the arrays have {H} hidden dimensions "
                         "(corrupt file)")
