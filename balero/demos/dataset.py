"""The demonstrations dataset: container, versioned on-disk format, validation.

File format (``.npz``, compressed; ``FORMAT_NAME`` / ``FORMAT_VERSION``):

=====================  ===========================  ==========================================================
key                    shape, dtype                 meaning
=====================  ===========================  ==========================================================
``format``             str                          "balero.demos.dataset"
``version``            int                          ``FORMAT_VERSION``
``style_names``        (9,) str                     name of label k
``sample_rate``        float                        200.0 (Hz)
``labels``             (N,) int                     style of each trial, 0..8
``lengths``            (N,) int                     frames T_i of each trial
``sequences``          (sum T_i, 14) float32        trials stacked: 7 angles (rad), 7 estimated velocities (rad/s)
``cup_paths``          (sum T_i, 3) float32         cup position (m, world frame) per frame
``ball_paths``         (sum T_i, 3) float32         ball centre (m, world frame) per frame
``commanded_lengths``  (N,) int                     samples M_i of each commanded trajectory
``commanded_times``    (sum M_i,) float64           episode times (s)
``commanded_q``        (sum M_i, 7) float64         joint angles given to the controller (rad)
``meta_<name>``        (N,) or (N, k)               per-trial metadata (see ``Demonstrations.metadata``)
``info``               str (JSON)                   provenance: seed, generator settings, acceptance figures
``checksum``           str                          SHA-256 over every other array, to refuse a damaged file
=====================  ===========================  ==========================================================

Frame i of trial n was recorded at episode time ``metadata["window_start"][n] + i / sample_rate``; the commanded
trajectory uses episode times, so ``balero.sim.simulate_episode(dataset.commanded[n], correction=False)`` replays
the trial exactly.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from importlib import resources

import numpy as np

from balero.atomic import atomic_write
from balero.demos.styles import STYLE_NAMES

FORMAT_NAME = "balero.demos.dataset"
FORMAT_VERSION = 1
OBS_DIM = 14


@dataclasses.dataclass
class Demonstrations:
    """A set of recorded Balero demonstrations.

    Attributes:
        sequences: list of N arrays (T_i, 14): 7 joint angles (rad), then 7 estimated velocities (rad/s).
        labels: (N,) int style labels, 0..8.
        style_names: the 9 style names, ``style_names[labels[n]]`` names trial n's style.
        sample_rate: recording rate (Hz), 200.0.
        cup_paths: list of N arrays (T_i, 3): cup position (m, world frame).
        ball_paths: list of N arrays (T_i, 3): ball centre (m, world frame).
        commanded: list of N tuples (times (M_i,) s, q (M_i, 7) rad): the joint trajectory given to the
            controller, in the form ``balero.sim.simulate_episode`` accepts.
        metadata: dict of per-trial arrays, each (N,) or (N, k); at least ``window_start`` (episode time of
            frame 0, s), ``catch_time`` (episode time of the declared catch, s), ``onset_time`` (s), ``seed``.
        info: provenance (generator settings, acceptance figures).
    """

    sequences: list
    labels: np.ndarray
    style_names: list
    sample_rate: float
    cup_paths: list
    ball_paths: list
    commanded: list
    metadata: dict
    info: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        self.labels = np.asarray(self.labels, dtype=int)
        self.style_names = list(self.style_names)
        self.sample_rate = float(self.sample_rate)
        self.metadata = {k: np.asarray(v) for k, v in self.metadata.items()}
        validate(self)

    def __len__(self) -> int:
        return len(self.sequences)

    @property
    def n_styles(self) -> int:
        return len(self.style_names)

    def counts(self) -> np.ndarray:
        """Trials per style, (n_styles,)."""
        return np.bincount(self.labels, minlength=self.n_styles)

    def subset(self, indices) -> "Demonstrations":
        """The trials at `indices`, as a new Demonstrations."""
        idx = np.asarray(indices, dtype=int).reshape(-1)
        return Demonstrations(
            sequences=[self.sequences[i] for i in idx], labels=self.labels[idx], style_names=self.style_names,
            sample_rate=self.sample_rate, cup_paths=[self.cup_paths[i] for i in idx],
            ball_paths=[self.ball_paths[i] for i in idx], commanded=[self.commanded[i] for i in idx],
            metadata={k: v[idx] for k, v in self.metadata.items()}, info=dict(self.info))

    def times(self, n: int) -> np.ndarray:
        """Episode times (T_n,) in s of trial n's frames."""
        return self.metadata["window_start"][n] + np.arange(len(self.sequences[n])) / self.sample_rate

    def style_statistics(self) -> list[dict]:
        """Per style, the medians over its trials of what tells the styles apart physically.

        Returns:
            One dict per style, in label order: ``trials``, ``seconds`` (trial length, s), ``cup_range`` ((3,)
            x, y, z range of the cup path, m), ``peak_speed`` (largest cup speed, m/s) and ``down_stroke``
            (the fastest downward cup speed, m/s, negative). The medians are NaN for a style with no trials.
        """
        def median(values, shape=()):
            return np.median(values, axis=0) if len(values) else np.full(shape, np.nan)

        out = []
        for k in range(self.n_styles):
            idx = np.flatnonzero(self.labels == k)
            paths = [np.asarray(self.cup_paths[i], dtype=float) for i in idx]
            velocities = [np.gradient(p, 1.0 / self.sample_rate, axis=0) for p in paths if len(p) > 1]
            out.append({"trials": int(idx.size),
                        "seconds": float(median([len(self.sequences[i]) / self.sample_rate for i in idx])),
                        "cup_range": median([np.ptp(p, axis=0) for p in paths], (3,)),
                        "peak_speed": float(median([np.linalg.norm(v, axis=1).max() for v in velocities])),
                        "down_stroke": float(median([v[:, 2].min() for v in velocities]))})
        return out

    def describe(self) -> str:
        """A short human-readable summary: sizes, then one row of physical medians per style."""
        seconds = np.array([len(s) for s in self.sequences]) / self.sample_rate
        lines = [f"{len(self)} Balero demonstrations at {self.sample_rate:g} Hz, "
                 f"{seconds.min():.2f}-{seconds.max():.2f} s long (median {np.median(seconds):.2f} s)",
                 f"  {'style':<33s} {'trials':>6s} {'length':>7s} {'cup range x / y / z':>20s} "
                 f"{'peak speed':>11s} {'down-stroke':>12s}",
                 f"  {'':<33s} {'':>6s} {'(s)':>7s} {'(m)':>20s} {'(m/s)':>11s} {'(m/s)':>12s}"]
        for k, (name, st) in enumerate(zip(self.style_names, self.style_statistics())):
            x, y, z = st["cup_range"]
            lines.append(f"  {k}: {name:<30s} {st['trials']:6d} {st['seconds']:7.2f} "
                         f"{x:6.2f} / {y:4.2f} / {z:4.2f} {st['peak_speed']:11.2f} {st['down_stroke']:12.2f}")
        lines.append("  (medians over each style's trials)")
        return "\n".join(lines)


def concatenate(datasets: list, info: dict | None = None) -> Demonstrations:
    """Joins datasets with the same styles and rate (e.g. a run and a top-up of one style).

    Per-trial metadata must have the same keys; 2-D entries of different widths are padded with NaN.

    Args:
        datasets: the Demonstrations to join, in order.
        info: provenance of the result; default ``{"parts": [each part's info]}``.

    Raises:
        ValueError: if the parts differ in styles, sample rate or metadata keys.
    """
    first = datasets[0]
    for d in datasets[1:]:
        if d.style_names != first.style_names or d.sample_rate != first.sample_rate:
            raise ValueError("datasets to join must have the same style names and sample rate")
        if set(d.metadata) != set(first.metadata):
            raise ValueError(f"datasets to join have different metadata keys: {sorted(set(d.metadata) ^ set(first.metadata))}")
    metadata = {}
    for key in first.metadata:
        parts = [np.asarray(d.metadata[key]) for d in datasets]
        if parts[0].ndim == 2:
            width = max(p.shape[1] for p in parts)
            parts = [np.pad(p.astype(float), ((0, 0), (0, width - p.shape[1])), constant_values=np.nan)
                     for p in parts]
        metadata[key] = np.concatenate(parts)
    join = lambda name: [x for d in datasets for x in getattr(d, name)]  # noqa: E731
    return Demonstrations(sequences=join("sequences"), labels=np.concatenate([d.labels for d in datasets]),
                          style_names=first.style_names, sample_rate=first.sample_rate,
                          cup_paths=join("cup_paths"), ball_paths=join("ball_paths"), commanded=join("commanded"),
                          metadata=metadata, info=info if info is not None else {"parts": [d.info for d in datasets]})


def replace_style(data: Demonstrations, label: int, new: Demonstrations, note: str = "") -> Demonstrations:
    """Replaces every trial of style `label` by the trials of `new`, which must all be of that style.

    The new trials take the old ones' places in the trial order (extra trials go to the end, missing ones leave
    their places out), so the rest of the dataset keeps its order and a learner sees the same shuffled sequence
    of styles. Used to regenerate one style after its nominal changed (``data/README.md``).

    Args:
        data: the dataset.
        label: the style to replace.
        new: the replacement trials (all labelled `label`).
        note: why, recorded in ``info["replaced"]``.

    Raises:
        ValueError: if `new` holds other styles or its metadata keys differ.
    """
    if np.any(new.labels != label):
        raise ValueError(f"the replacement trials must all be of style {label}, got labels {sorted(set(new.labels))}")
    old_at = np.nonzero(data.labels == label)[0]
    joined = concatenate([data, new], info=dict(data.info))
    new_idx = len(data) + np.arange(len(new))
    order = []
    slots = iter(new_idx)
    for i in range(len(data)):
        if data.labels[i] != label:
            order.append(i)
        else:
            nxt = next(slots, None)
            if nxt is not None:
                order.append(nxt)
    order.extend(slots)
    result = joined.subset(order)
    result.info = dict(data.info)
    result.info.setdefault("replaced", []).append(
        {"label": int(label), "old_trials": int(old_at.size), "new_trials": len(new), "note": note,
         "new_info": new.info})
    return result


REQUIRED_METADATA = ("window_start", "catch_time", "onset_time", "seed")


def validate(data: Demonstrations) -> None:
    """Checks a Demonstrations for consistency.

    Raises:
        ValueError: naming the first problem found.
    """
    n = len(data.sequences)
    if n == 0:
        raise ValueError("a dataset needs at least one trial")
    if data.labels.shape != (n,):
        raise ValueError(f"labels has shape {data.labels.shape}, expected ({n},)")
    if data.labels.min() < 0 or data.labels.max() >= len(data.style_names):
        raise ValueError(f"labels must be in 0..{len(data.style_names) - 1}, got {data.labels.min()}.."
                         f"{data.labels.max()}")
    if not data.sample_rate > 0:
        raise ValueError(f"sample_rate must be > 0, got {data.sample_rate}")
    for name, arrays, cols in (("sequence", data.sequences, OBS_DIM), ("cup path", data.cup_paths, 3),
                               ("ball path", data.ball_paths, 3)):
        if len(arrays) != n:
            raise ValueError(f"{len(arrays)} {name}s for {n} trials")
        for i, a in enumerate(arrays):
            a = np.asarray(a)
            if a.ndim != 2 or a.shape[1] != cols:
                raise ValueError(f"{name} {i} has shape {a.shape}, expected (T, {cols})")
            if a.shape[0] != np.shape(data.sequences[i])[0]:
                raise ValueError(f"{name} {i} has {a.shape[0]} frames, its sequence {np.shape(data.sequences[i])[0]}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name} {i} has non-finite values")
    if len(data.commanded) != n:
        raise ValueError(f"{len(data.commanded)} commanded trajectories for {n} trials")
    for i, c in enumerate(data.commanded):
        if not (isinstance(c, tuple) and len(c) == 2):
            raise ValueError(f"commanded trajectory {i} must be a (times, q) tuple")
        t, q = np.asarray(c[0]), np.asarray(c[1])
        if t.ndim != 1 or q.shape != (t.size, 7):
            raise ValueError(f"commanded trajectory {i}: times {t.shape} and q {q.shape}, expected (M,) and (M, 7)")
        if t.size < 4 or not np.all(np.diff(t) > 0) or not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
            raise ValueError(f"commanded trajectory {i} must have >= 4 finite samples at increasing times")
    for key in REQUIRED_METADATA:
        if key not in data.metadata:
            raise ValueError(f"metadata lacks {key!r}")
    for key, v in data.metadata.items():
        if v.shape[:1] != (n,):
            raise ValueError(f"metadata {key!r} has shape {v.shape}, expected ({n}, ...)")


def _checksum(arrays: dict) -> str:
    h = hashlib.sha256()
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(key.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _to_arrays(data: Demonstrations) -> dict:
    lengths = np.array([len(s) for s in data.sequences])
    commanded_lengths = np.array([len(c[0]) for c in data.commanded])
    arrays = {
        "format": np.array(FORMAT_NAME), "version": np.array(FORMAT_VERSION),
        "style_names": np.array(data.style_names), "sample_rate": np.array(data.sample_rate),
        "labels": data.labels.astype(np.int64), "lengths": lengths,
        "sequences": np.concatenate(data.sequences).astype(np.float32),
        "cup_paths": np.concatenate(data.cup_paths).astype(np.float32),
        "ball_paths": np.concatenate(data.ball_paths).astype(np.float32),
        "commanded_lengths": commanded_lengths,
        "commanded_times": np.concatenate([np.asarray(c[0], float) for c in data.commanded]),
        "commanded_q": np.concatenate([np.asarray(c[1], float) for c in data.commanded]),
        "info": np.array(json.dumps(data.info, default=_json_default)),
    }
    for key, v in data.metadata.items():
        arrays[f"meta_{key}"] = np.asarray(v)
    arrays["checksum"] = np.array(_checksum(arrays))
    return arrays


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def save(data: Demonstrations, path: str | os.PathLike) -> None:
    """Writes `data` to `path` (compressed ``.npz``, format above) atomically: a temp file, then ``os.replace``.

    Sequences and paths are stored as float32 (the sensor noise is far above its resolution); commanded
    trajectories as float64, so a replay is exact.
    """
    validate(data)
    arrays = _to_arrays(data)
    with atomic_write(path) as f:
        np.savez_compressed(f, **arrays)


def _split(flat: np.ndarray, lengths: np.ndarray) -> list:
    return list(np.split(flat, np.cumsum(lengths)[:-1])) if len(lengths) else []


def load(path: str | os.PathLike) -> Demonstrations:
    """Reads a dataset written by :func:`save`, checking its format, version, checksum and consistency.

    Args:
        path: the ``.npz`` file.

    Returns:
        The Demonstrations; sequences and paths as float64 arrays.

    Raises:
        FileNotFoundError: if `path` does not exist.
        ValueError: if the file is truncated, damaged, not a balero dataset, or of an unknown version.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no dataset at {path!r}")
    _check_is_npz(path)
    from balero.learn.npzfile import read_npz

    try:  # every member checked: plain arrays only, never numpy's advice to load a damaged file with pickle
        arrays = read_npz(path, name=repr(path))
    except ValueError as err:
        raise ValueError(f"{path!r} is not a readable balero dataset (truncated or damaged?): "
                         f"{str(err).removeprefix(repr(path)).lstrip(',: ')}") from err
    if str(arrays.get("format", "")) != FORMAT_NAME:
        raise ValueError(f"{path!r} is not a balero demonstrations dataset (format {arrays.get('format')!r})")
    version = int(arrays.get("version", -1))
    if version != FORMAT_VERSION:
        raise ValueError(f"{path!r} has dataset format version {version}, this balero reads {FORMAT_VERSION}")
    stored = str(arrays.pop("checksum", ""))
    if stored != _checksum(arrays):
        raise ValueError(f"{path!r} is damaged: its checksum does not match its contents")
    try:
        lengths = arrays["lengths"]
        seqs = _split(arrays["sequences"].astype(float), lengths)
        cups = _split(arrays["cup_paths"].astype(float), lengths)
        balls = _split(arrays["ball_paths"].astype(float), lengths)
        cl = arrays["commanded_lengths"]
        commanded = list(zip(_split(arrays["commanded_times"], cl), _split(arrays["commanded_q"], cl)))
        metadata = {k[5:]: v for k, v in arrays.items() if k.startswith("meta_")}
        return Demonstrations(sequences=seqs, labels=arrays["labels"], style_names=list(arrays["style_names"]),
                              sample_rate=float(arrays["sample_rate"]), cup_paths=cups, ball_paths=balls,
                              commanded=commanded, metadata=metadata, info=json.loads(str(arrays["info"])))
    except (KeyError, ValueError) as err:
        raise ValueError(f"{path!r} is an inconsistent balero dataset: {err}") from err


def _check_is_npz(path: str) -> None:
    """Refuse, by its first bytes, a file that is not a zip archive (.npz) before numpy guesses at it (a text file
    would get numpy's misleading hint about ``allow_pickle``)."""
    if os.path.isdir(path):
        raise ValueError(f"{path!r} is a folder, not a balero dataset (a .npz file written by balero.demos.save)")
    from balero.paths import not_a_zip_archive

    kind = not_a_zip_archive(path)
    if kind is None:
        return
    raise ValueError(f"{path!r} is not a readable balero dataset: it is {kind}, and balero reads the .npz files that "
                     "balero.demos.save writes (`balero demos` makes one)")


def default_path() -> str:
    """Path of the shipped default dataset (``balero/demos/data/demonstrations.npz``)."""
    return str(resources.files("balero.demos").joinpath("data", "demonstrations.npz"))


def load_default() -> Demonstrations:
    """The shipped 124-trial default dataset (see ``balero/demos/data/README.md`` for how it was made)."""
    return load(default_path())


__all__ = ["Demonstrations", "FORMAT_NAME", "concatenate", "FORMAT_VERSION", "STYLE_NAMES", "default_path", "load",
           "load_default", "save", "validate"]
