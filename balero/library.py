"""A learned motion-template library on disk: save, load, describe.

A library is a fitted :class:`balero.learn.BayesianLGSSMMixture` plus what a user needs to execute and read
its templates: the sample rate of the recordings, the names of the observed dimensions and, when the training
data had them, the indices of the member demonstrations of each template.

On-disk format (``FORMAT_VERSION`` 1) is a directory::

    LIBRARY/
      library.json   {"format": "balero-library", "version": 1, "sample_rate": 200.0,
                      "obs_names": [...14 names...], "members": [[int, ...], ...] (one list per template),
                      "n_templates": int, "created": ISO time, "balero_version": str, "info": {...}}
      model.npz      the estimator in balero.learn's own versioned format

The directory is written next to its final place and renamed over it, so an interrupted save never leaves a
half-written library behind, and an existing library is only replaced once the new one is complete: at every
instant the path holds the complete old or the complete new library (see ``_replace_dir``). A path that exists and
is not a balero library (no ``library.json`` with the format tag) is never replaced: ``save`` refuses it. ``load``
opens the directory once and reads both files relative to that descriptor (``_read_snapshot``), so a load beside a
process saving over the path returns one save's ``library.json`` with the same save's ``model.npz``, never a mix;
a ``model.npz`` whose arrays disagree with each other (shapes) or hold NaN is refused naming the file and the field
(``balero.learn.persistence``).

``load`` and ``from_fit`` check the metadata against the model: ``sample_rate`` > 0 and finite, ``obs_names`` as
many strings as the model has observed dimensions, ``members`` a list (one per template, or empty) of lists of
distinct non-negative sequence indices.

This module never imports pydrake: a library can be inspected on a machine without Drake.
"""

from __future__ import annotations

import ctypes
import datetime
import errno
import json
import math
import numbers
import os
import shutil
import stat
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from balero import arm
from balero.learn import BayesianLGSSMMixture
from balero.learn.persistence import load_mixture
from balero.learn.templates import DYNAMICS_THRESHOLD, MOVEMENT_THRESHOLD
from balero.paths import check_writable_folder

FORMAT_NAME = "balero-library"
FORMAT_VERSION = 1
_META_FILE = "library.json"
_MODEL_FILE = "model.npz"

JOINT_NAMES = arm.JOINT_NAMES
"""The 7 joints in SARCOS/human (SL) order (:data:`balero.arm.JOINT_NAMES`, Drake-free)."""

OBS_NAMES = arm.OBS_NAMES
"""Default names of the 14 observed dimensions: 7 joint angles (rad) then 7 joint velocities (rad/s)."""


@dataclass
class TemplateLibrary:
    """A fitted template library.

    Attributes:
        model: the fitted mixture; template ``k`` is its template ``k`` (0..n_templates-1): one or a group of its
            components (docs/math.md §16).
        sample_rate: sample rate of the training recordings and of generated movements (in Hz).
        obs_names: names of the observed dimensions, length ``obs_dim``.
        members: per template, indices (into the training sequences) of its member demonstrations
            (argmax responsibility), or an empty list when unknown.
        info: free-form JSON-serialisable facts about the fit (data source, restarts, timings, ...).
    """

    model: BayesianLGSSMMixture
    sample_rate: float = 200.0
    obs_names: tuple[str, ...] = OBS_NAMES
    members: list[list[int]] = field(default_factory=list)
    info: dict = field(default_factory=dict)

    @property
    def n_templates(self) -> int:
        """Number of templates (the model's ``n_templates_``: groups of its components)."""
        return int(self.model.n_templates_)

    @property
    def obs_dim(self) -> int:
        return len(self.obs_names)

    def sample(self, n_samples=1, template=None, n_timesteps=None, random_state=None, noise=True,
               observation_noise=None, component=None):
        """Generate movements of a template (or, with ``component``, of one of the model's components); the
        contract of ``BayesianLGSSMMixture.sample``.

        Returns:
            (X, y): X of shape (n_samples, n_timesteps, obs_dim) in recorded units (rad, rad/s), y (n_samples,)
            the template (or component) of each movement.
        """
        return self.model.sample(
            n_samples, template=template, component=component, n_timesteps=n_timesteps, random_state=random_state,
            noise=noise, observation_noise=observation_noise,
        )

    def recut(self, n_templates) -> "TemplateLibrary":
        """A new library with the model's merge tree cut into ``n_templates`` templates (None: the automatic cut),
        without refitting; members are regrouped from the training fit's responsibilities. This library is left
        as it is.

        Raises:
            ValueError: on a number outside 1..n_components, or a library whose templates are its components.
        """
        import copy

        model = copy.deepcopy(self.model).recut(n_templates)
        members = []
        if self.members:
            labels = np.argmax(model._to_templates(model.responsibilities_), axis=1)
            members = [np.flatnonzero(labels == t).tolist() for t in range(model.n_templates_)]
        info = dict(self.info, recut_from=self.n_templates)
        return TemplateLibrary(model=model, sample_rate=self.sample_rate, obs_names=self.obs_names, members=members,
                               info=info)

    def template(self, k: int):
        """The reference ``(library, k)`` that :func:`balero.sim.simulate_episode` accepts for template ``k``."""
        self._check_template(k)
        return (self, int(k))

    def _check_template(self, k) -> None:
        if not isinstance(k, (int, np.integer)) or not 0 <= int(k) < self.n_templates:
            raise ValueError(f"template {k!r} does not exist: the library has templates 0..{self.n_templates - 1}")

    @classmethod
    def from_fit(cls, model, sequences=None, *, sample_rate=200.0, obs_names=OBS_NAMES, info=None):
        """Wrap a fitted model; members are read off ``model.predict(sequences)`` when sequences are given."""
        members = []
        if sequences is not None:
            labels = model.predict(sequences)
            members = [np.flatnonzero(labels == k).tolist() for k in range(model.n_templates_)]
        sample_rate, obs_names, members = _checked_metadata(model, sample_rate, obs_names, members, "from_fit")
        return cls(model=model, sample_rate=sample_rate, obs_names=obs_names, members=members, info=dict(info or {}))

    # ------------------------------------------------------------------------------------------------ disk
    def save(self, path) -> Path:
        """Write the library directory atomically (see the module docstring). Returns the path.

        Raises:
            ValueError: ``path`` exists and is not a balero library, or its folder cannot be written (checked
                before anything is written; see :func:`check_save_target`).
        """
        path = check_save_target(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
        try:
            self.model.save(tmp / _MODEL_FILE)
            meta = {
                "format": FORMAT_NAME,
                "version": FORMAT_VERSION,
                "sample_rate": self.sample_rate,
                "obs_names": list(self.obs_names),
                "n_templates": self.n_templates,
                "members": [list(map(int, m)) for m in self.members],
                "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                "balero_version": _balero_version(),
                "info": to_jsonable(self.info),
            }
            (tmp / _META_FILE).write_text(json.dumps(meta, indent=2))
            tmp.chmod(0o755)  # mkdtemp makes it private; a library is meant to be shared
            _replace_dir(tmp, path)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return path

    @classmethod
    def load(cls, path) -> "TemplateLibrary":
        """Load a library directory written by :meth:`save`.

        Raises:
            FileNotFoundError: nothing at ``path``.
            ValueError: the directory is not a balero library, has another format version, or is corrupt.
        """
        path = Path(path)
        meta_file = path / _META_FILE
        meta_bytes, model_bytes = _read_snapshot(path)  # both files of one save, whatever saves over the path
        try:
            meta = json.loads(meta_bytes.decode("utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ValueError(f"{meta_file} is corrupt: {err}") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
            raise ValueError(f"{meta_file} is not a balero library description (format={meta.get('format')!r})"
                             if isinstance(meta, dict) else f"{meta_file} is corrupt: not a JSON object")
        if meta.get("version") != FORMAT_VERSION:
            raise ValueError(f"{path} has library format version {meta.get('version')!r}; this balero reads "
                             f"version {FORMAT_VERSION}")
        for key in ("sample_rate", "obs_names", "members", "n_templates"):
            if key not in meta:
                raise ValueError(f"{meta_file} is corrupt: missing {key!r}")
        if model_bytes is None:
            raise FileNotFoundError(f"no model file at {path / _MODEL_FILE}")
        model = load_mixture(BayesianLGSSMMixture, path / _MODEL_FILE, data=model_bytes)
        n_templates = meta["n_templates"]
        if not _is_int(n_templates) or int(model.n_templates_) != n_templates:
            raise ValueError(f"{path} is inconsistent: library.json says {n_templates!r} templates, the "
                             f"model has {model.n_templates_}")
        info = meta.get("info", {})
        if not isinstance(info, dict):
            raise ValueError(f"{meta_file} is corrupt: 'info' must be a JSON object, got {type(info).__name__}")
        sample_rate, obs_names, members = _checked_metadata(model, meta["sample_rate"], meta["obs_names"],
                                                            meta["members"], str(meta_file))
        return cls(model=model, sample_rate=sample_rate, obs_names=obs_names, members=members, info=info)

    # ------------------------------------------------------------------------------------------- describe
    def describe(self, tree: bool = False) -> str:
        """A human-readable summary of the templates (what ``balero show`` prints); with ``tree``, the merge tree
        over the components too (``balero show --tree``)."""
        m = self.model
        lines = [f"balero template library: {self.n_templates} templates of {m.n_components_} components, "
                 f"obs_dim {self.obs_dim}, sample rate {self.sample_rate:g} Hz"]
        lb = getattr(m, "lower_bound_", None)
        if lb is not None:
            lines.append(f"lower bound {lb:.6g} after {_iterations(m)} (converged: {getattr(m, 'converged_', '?')})")
        weights = np.asarray(m.template_weights_)
        n_steps = np.asarray(m.template_n_timesteps_)
        radius = _spectral_radii(m)
        lines.append("")
        lines.append(f"{'template':>8} {'weight':>7} {'members':>7} {'T':>5} {'duration s':>10} {'rho(A)':>7}  components")
        for k in range(self.n_templates):
            n_members = len(self.members[k]) if k < len(self.members) else 0
            comps = m.template_components(k)
            lines.append(f"{k:>8d} {weights[k]:>7.3f} {n_members:>7d} {int(n_steps[k]):>5d} "
                         f"{n_steps[k] / self.sample_rate:>10.2f} {radius[comps].max():>7.3f}  "
                         f"{' '.join(map(str, comps))}")
        for key in ("data", "ari", "nmi"):
            if key in self.info:
                lines.append(f"{key}: {self.info[key]}")
        if tree:
            lines += ["", *describe_tree(m)]
        return "\n".join(lines)


def describe_tree(model) -> list[str]:
    """The merge tree over a model's components as text lines: one merge a line, from the first (docs/math.md §16)."""
    t = model.template_tree_
    K = t.n_components
    if K == 1:
        return ["merge tree: one component, nothing to merge"]
    if not t.grouped:
        return ["merge tree: none (every component is a template: template_rule='components' or an older model)"]
    lines = [f"merge tree over {K} components (separation: max of dynamics / {DYNAMICS_THRESHOLD:g} nats per frame "
             f"per dimension and movement / {MOVEMENT_THRESHOLD:g} standard errors; the automatic cut stops before "
             "the first merge at 1 or more)",
             f"{'merge':>5} {'joins':>15} {'separation':>10} {'dynamics':>9} {'movement':>9} {'templates after':>15}"]
    names = {k: str(k) for k in range(K)}
    for i, row in enumerate(t.linkage):
        a, b = int(row[0]), int(row[1])
        names[K + i] = f"({names[a]} {names[b]})"
        if K - i == model.n_templates_:
            lines.append(f"{'':>5} --- the library is cut here: {model.n_templates_} templates ---")
        lines.append(f"{i + 1:>5} {names[a] + ' + ' + names[b]:>15} {t.separations[i]:>10.3f} {t.dynamics[i]:>9.3f} "
                     f"{t.movement[i]:>9.3f} {K - i - 1:>15d}")
    if model.n_templates_ == K:
        lines.append("(cut before the first merge: every component is a template)")
    return lines


def _iterations(model) -> str:
    """The fit's VB rounds, as its two phases when it had both: ``53 iterations (3 choosing the templates, then 50
    with mu_t free)``; the second phase's rounds are those after the bound re-evaluated at the switch."""
    n_iter = getattr(model, "n_iter_", None)
    if not isinstance(n_iter, int):
        return "? iterations"
    switches, bounds = getattr(model, "phase_switches_", None) or [], getattr(model, "lower_bounds_", None) or []
    if not switches or not isinstance(switches[0], int) or not 0 < switches[0] < len(bounds):
        return f"{n_iter} iterations"
    refine = len(bounds) - 1 - switches[0]
    return f"{n_iter} iterations ({n_iter - refine} choosing the templates, then {refine} with mu_t free)"


def is_library(path) -> bool:
    """Whether ``path`` is a directory whose ``library.json`` carries balero's library format tag (any version)."""
    try:
        meta = json.loads((Path(path) / _META_FILE).read_text())
    except (OSError, ValueError):  # missing, unreadable, not UTF-8 or not JSON (all ValueError subclasses)
        return False
    return isinstance(meta, dict) and meta.get("format") == FORMAT_NAME


def check_save_target(path) -> Path:
    """Check, before any work, that :meth:`TemplateLibrary.save` may write ``path``.

    Args:
        path: the library directory to write.

    Returns:
        ``path`` as a Path.

    Raises:
        ValueError: ``path`` exists and is not a balero library (balero never replaces what it did not write), or
            its folder cannot be written.
    """
    path = Path(path)
    if os.path.lexists(path) and not is_library(path):
        kind = "folder" if path.is_dir() else "file"
        raise ValueError(f"refusing to save a library at {path}: it is an existing {kind} that is not a balero "
                         f"library (no {_META_FILE} with format {FORMAT_NAME!r}); choose a new path or remove it "
                         "yourself")
    check_writable_folder(path.parent)
    return path


_SNAPSHOT_TRIES = 20
"""Reads of a library's folder tried, while saves keep replacing it, before :func:`_read_snapshot` gives up."""


def _read_snapshot(path: Path) -> tuple[bytes, bytes | None]:
    """The bytes of ``library.json`` and ``model.npz`` (None when it is missing) of one and the same save of the
    library at ``path``.

    :meth:`TemplateLibrary.save` replaces the whole folder in one step (``_replace_dir``), so the folder is opened
    once and both files are read relative to that descriptor: they are the files of the folder the path named when
    it was opened, even if a save swaps another folder in meanwhile. A save that then removes the old folder
    before its files were opened is seen (the path names another folder by then) and the read starts again.

    Raises:
        FileNotFoundError: nothing at ``path``.
        ValueError: ``path`` is not a folder with ``library.json``, or a file cannot be read.
    """
    if not _HAS_DIR_FD:  # (Windows: no descriptor-relative opens; save is not atomic there either)
        meta = _read_file(path, path / _META_FILE)
        return meta, _read_file(path, path / _MODEL_FILE) if (path / _MODEL_FILE).exists() else None
    for _ in range(_SNAPSHOT_TRIES):
        try:
            folder = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
        except FileNotFoundError:
            if os.path.lexists(path):  # a dangling link
                raise FileNotFoundError(f"no template library at {path} (a link whose target is missing)") from None
            raise FileNotFoundError(f"no template library at {path}") from None
        except NotADirectoryError:
            raise ValueError(f"{path} is not a balero template library (expected a directory with "
                             f"{_META_FILE})") from None
        except OSError as err:
            raise ValueError(f"{path}: cannot open the library folder: {err.strerror or err}") from None
        opened = []
        try:
            try:
                for name in (_META_FILE, _MODEL_FILE):
                    opened.append(os.open(name, os.O_RDONLY, dir_fd=folder))
            except FileNotFoundError:
                if not _same_folder(path, folder):
                    continue  # a save replaced the folder and removed this one: read the new one
                if not opened:
                    raise ValueError(f"{path} is not a balero template library (expected a directory with "
                                     f"{_META_FILE})") from None
                return _read_fd(path / _META_FILE, opened[0]), None  # load says so once library.json is checked
            except OSError as err:
                raise ValueError(f"{path}: cannot open {name}: {err.strerror or err}") from None
            return _read_fd(path / _META_FILE, opened[0]), _read_fd(path / _MODEL_FILE, opened[1])
        finally:
            for fd in opened:
                os.close(fd)
            os.close(folder)
    raise ValueError(f"{path}: the library was replaced {_SNAPSHOT_TRIES} times while it was being read; try again")


_HAS_DIR_FD = os.open in os.supports_dir_fd and hasattr(os, "O_DIRECTORY")


def _same_folder(path: Path, folder: int) -> bool:
    """Whether ``path`` still names the folder open as the descriptor ``folder``."""
    try:
        now, then = os.stat(path), os.fstat(folder)
    except OSError:
        return False
    return (now.st_dev, now.st_ino) == (then.st_dev, then.st_ino)


def _read_fd(name: Path, fd: int) -> bytes:
    """The whole content of the open regular file ``fd`` (left open), named ``name`` in messages."""
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        raise ValueError(f"{name} is not a regular file")
    chunks = []
    try:
        while chunk := os.read(fd, 1 << 20):
            chunks.append(chunk)
    except OSError as err:
        raise ValueError(f"{name}: cannot read it: {err.strerror or err}") from None
    return b"".join(chunks)


def _read_file(path: Path, name: Path) -> bytes:
    if not path.exists():
        raise FileNotFoundError(f"no template library at {path}")
    if not path.is_dir() or not (path / _META_FILE).is_file():
        raise ValueError(f"{path} is not a balero template library (expected a directory with {_META_FILE})")
    fd = os.open(name, os.O_RDONLY)
    try:
        return _read_fd(name, fd)
    finally:
        os.close(fd)


def _is_int(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _checked_metadata(model, sample_rate, obs_names, members, where: str):
    """Validate a library's metadata against its model; returns (sample_rate, obs_names, members) normalised.

    Raises:
        ValueError: naming ``where`` (the file or the call), the field, what it must be and what it is.
    """
    if isinstance(sample_rate, bool) or not isinstance(sample_rate, numbers.Real) or \
            not (math.isfinite(sample_rate) and sample_rate > 0):
        raise ValueError(f"{where}: sample_rate must be a finite number > 0 (Hz), got {sample_rate!r}")
    obs_dim = int(np.asarray(model.mean_).size)
    if isinstance(obs_names, (str, bytes)) or not isinstance(obs_names, (list, tuple)) or \
            not all(isinstance(n, str) for n in obs_names):
        raise ValueError(f"{where}: obs_names must be a list of {obs_dim} strings, got {obs_names!r:.200}")
    if len(obs_names) != obs_dim:
        raise ValueError(f"{where}: obs_names has {len(obs_names)} names, but the model has obs_dim {obs_dim}")
    n_templates = int(model.n_templates_)
    if not isinstance(members, list) or not all(isinstance(m, list) for m in members):
        raise ValueError(f"{where}: members must be a list of lists of sequence indices, got {members!r:.200}")
    if len(members) not in (0, n_templates):
        raise ValueError(f"{where}: members has {len(members)} lists, expected one per template ({n_templates}) "
                         "or none")
    seen = set()
    for k, m in enumerate(members):
        for n in m:
            if not _is_int(n) or n < 0:
                raise ValueError(f"{where}: members of template {k} must be sequence indices (integers >= 0), "
                                 f"got {n!r}")
            if n in seen:
                raise ValueError(f"{where}: sequence {n} is listed more than once (each is a member of one template)")
            seen.add(n)
    return float(sample_rate), tuple(obs_names), [[int(n) for n in m] for m in members]


def _spectral_radii(model) -> np.ndarray:
    radius = getattr(model, "spectral_radius_", None)
    if radius is None:
        return np.full(int(model.n_components_), np.nan)
    return np.asarray(radius, float)


def _replace_dir(src: Path, dst: Path) -> None:
    """Move the complete directory ``src`` to ``dst``, replacing an existing ``dst`` only at the very end.

    An existing ``dst`` is swapped with ``src`` in one atomic step where the system can (Linux ``renameat2`` with
    ``RENAME_EXCHANGE``), so the path holds the old or the new directory at every instant. Elsewhere the old one is
    moved aside and moved back if the second rename fails or is interrupted (any exception, Ctrl-C included).
    """
    if not os.path.lexists(dst):
        os.replace(src, dst)
        return
    if _exchange(src, dst):
        shutil.rmtree(src, ignore_errors=True)  # src now holds the old library
        return
    old = Path(tempfile.mkdtemp(prefix=f".{dst.name}.old-", dir=dst.parent))
    os.rmdir(old)
    os.replace(dst, old)
    try:
        os.replace(src, dst)
    except BaseException:
        os.replace(old, dst)
        raise
    shutil.rmtree(old, ignore_errors=True)


_AT_FDCWD = -100
_RENAME_EXCHANGE = 2
try:
    _renameat2 = ctypes.CDLL(None, use_errno=True).renameat2  # glibc >= 2.28
    _renameat2.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint)
except (AttributeError, OSError, TypeError):  # macOS, musl, Windows: the fallback of _replace_dir
    _renameat2 = None


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap the paths ``a`` and ``b``; False (nothing done) where the system or file system cannot."""
    if _renameat2 is None:
        return False
    if _renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV):
        return False
    raise OSError(err, os.strerror(err), str(b))


def to_jsonable(obj):
    """Convert numpy scalars/arrays inside ``obj`` (dicts, lists, tuples) to plain JSON types."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _balero_version() -> str:
    from balero import __version__

    return __version__
