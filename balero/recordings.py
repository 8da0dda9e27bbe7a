"""Plain recording files in: folders of CSV files, long-form CSV or Parquet, and ``.npz`` arrays.

``load_recordings(path)`` reads any of these into a :class:`Recordings` (the layouts and rules are in
``docs/formats.md``):

* a **folder of CSV files**, one trial per file (``*.csv``, in name order), a header row naming the columns;
* **one CSV or Parquet file in long form**, a ``trial`` column saying which trial each row belongs to;
* an **``.npz`` of arrays**, one ``(T_i, D)`` array per trial, or one ``(N, T, D)`` array.

Reserved columns: ``time`` (s; gives the sample times), ``label`` (a class per trial, for scoring only) and, in
long form, ``trial``. Every other column is data unless ``columns`` picks and orders them.

**Sample times.** Without a ``time`` column the rows are taken as uniformly sampled at ``sample_rate`` (default
:data:`DEFAULT_SAMPLE_RATE`). With one, the times must strictly increase within a trial; the rate is
``sample_rate`` if given, else 1 / (the median time step over all trials). A trial whose every step is within
:data:`UNIFORM_TOLERANCE` of that period is kept as recorded; any other is resampled by linear interpolation,
per column, at ``t_0 + k / rate`` for every such time up to its last sample (linear: it never overshoots the
recorded values; a gap is bridged by a straight line).

**Velocities.** ``estimate_velocities=True`` appends, for each data column ``c``, its Savitzky-Golay derivative
(``scipy.signal.savgol_filter``, quadratic, ``deriv=1``) named ``v_<c>`` (``q_<j>`` becomes ``v_<j>``, so the
arm's 7 angle columns give its 14), the way the presenter's recording estimates its velocities
(``balero.demos.recording``: 11 samples at 200 Hz, a 55 ms window). At another rate the window keeps its 55 ms:
the odd number of samples nearest ``0.055 * rate``, at least 5.

Every problem is a ``ValueError`` naming the file, and where it applies the row (1 = the first data row), the
column and the value.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np

from balero.arm import OBS_NAMES

DEFAULT_SAMPLE_RATE = 200.0
"""Rate (Hz) of recordings without a ``time`` column, unless told otherwise."""
UNIFORM_TOLERANCE = 0.01
"""A trial is uniformly sampled when every time step is within this fraction of the period of the rate."""
VELOCITY_WINDOW_SECONDS = 0.055
"""Savitzky-Golay window of the velocity estimate (s): the presenter's 11 samples at 200 Hz."""
VELOCITY_ORDER = 2
"""Savitzky-Golay polynomial order of the velocity estimate (as ``balero.demos.recording.SAVGOL_ORDER``)."""
MIN_ROWS = 3
"""Fewest samples a trial may have (the learner needs at least 2 steps; 3 to say anything about dynamics)."""
RESERVED = ("time", "label", "trial")
"""Column names that are never data."""


@dataclasses.dataclass
class Recordings:
    """Trials read from plain files.

    Attributes:
        sequences: N arrays (T_i, D), float64, in the units of the files, uniformly sampled at ``sample_rate``.
        columns: the D column names, in the order of the arrays' columns.
        sample_rate: (Hz).
        trial_names: N names: a file's stem (folder of CSV), the ``trial`` value (long form), the array key (npz).
        sources: N source files, one per trial.
        labels: (N,) int codes into ``label_names`` when the files have a ``label`` column (npz: a ``labels``
            array), else None.
        label_names: the distinct labels as strings (numerically ordered when they are all integers), or [].
        resampled: names of the trials resampled to the uniform rate (irregular ``time``).
    """

    sequences: list
    columns: tuple
    sample_rate: float
    trial_names: list
    sources: list
    labels: np.ndarray | None = None
    label_names: list = dataclasses.field(default_factory=list)
    resampled: list = dataclasses.field(default_factory=list)

    def __len__(self) -> int:
        return len(self.sequences)

    @property
    def obs_dim(self) -> int:
        return len(self.columns)

    def describe(self) -> str:
        """One line: trials, columns, rate, lengths."""
        seconds = np.array([len(s) for s in self.sequences]) / self.sample_rate
        labels = f", {len(self.label_names)} labels" if self.labels is not None else ""
        return (f"{len(self)} trials, {self.obs_dim} columns ({', '.join(self.columns)}), {self.sample_rate:g} Hz, "
                f"{seconds.min():.2f}-{seconds.max():.2f} s long{labels}"
                + (f"; {len(self.resampled)} resampled to the uniform rate" if self.resampled else ""))


# --------------------------------------------------------------------------------------------- entry point
def load_recordings(path, *, columns=None, sample_rate=None, estimate_velocities=False) -> Recordings:
    """Reads plain recordings (see the module docstring for the formats and rules).

    Args:
        path: a folder of ``*.csv`` files, a long-form ``.csv`` or ``.parquet`` file, or an ``.npz`` file.
        columns: names of the data columns to keep, in this order; default every non-reserved column.
        sample_rate: (Hz) the rate of files without ``time``; with ``time``, the uniform rate to resample to.
        estimate_velocities: append Savitzky-Golay velocities of every data column.

    Returns:
        The Recordings.

    Raises:
        FileNotFoundError: nothing at ``path``.
        ValueError: a format it does not read, or a problem in a file (named with its row, column and value).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no recordings at {path}")
    if sample_rate is not None and not (math.isfinite(sample_rate) and sample_rate > 0):
        raise ValueError(f"sample rate must be a positive number of Hz, got {sample_rate}")
    columns = None if columns is None else [str(c) for c in columns]
    if columns is not None:
        _check_requested(columns)
    if path.is_dir():
        trials = _read_csv_folder(path, columns)
    elif path.suffix.lower() in (".csv", ".parquet", ".pq"):
        trials = _read_long(path, columns)
    elif path.suffix.lower() == ".npz":
        trials = _read_npz(path, columns)
    else:
        raise ValueError(f"{path}: not a format balero reads (a folder of .csv files, a long-form .csv or "
                         f".parquet file, or an .npz file)")
    return _assemble(trials, sample_rate, estimate_velocities)


@dataclasses.dataclass
class _Trial:
    """One trial as read: values (T, D), names, times (T,) or None, label (str) or None, where from."""

    name: str
    source: str
    values: np.ndarray
    columns: list
    times: np.ndarray | None
    label: str | None


def _check_requested(columns):
    if not columns:
        raise ValueError("--columns names no column")
    duplicates = sorted({c for c in columns if columns.count(c) > 1})
    if duplicates:
        raise ValueError(f"--columns names {', '.join(map(repr, duplicates))} more than once")
    reserved = [c for c in columns if c in RESERVED]
    if reserved:
        raise ValueError(f"--columns cannot pick {', '.join(map(repr, reserved))}: reserved for sample times, "
                         "labels and trial names")


# ------------------------------------------------------------------------------------------------- CSV
def _read_csv_folder(folder: Path, columns) -> list[_Trial]:
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() == ".csv")
    if not files:
        raise ValueError(f"{folder}: no .csv files in this folder")
    trials = []
    for file in files:
        frame = _read_csv_frame(file)
        if "trial" in frame.columns:
            raise ValueError(f"{file}: has a 'trial' column; in a folder, each file is one trial (a single "
                             "long-form file goes by its own path)")
        trials.append(_trial_from_frame(frame, file, file.stem, columns, row_offset=0))
    _check_same_columns(trials, columns)
    return trials


def _read_csv_frame(file: Path):
    """The file as a DataFrame of strings (so that a bad value can be reported as written)."""
    import pandas as pd

    with open(file, newline="", encoding="utf-8-sig") as f:
        try:
            header = next(csv.reader(f), None)
        except (csv.Error, UnicodeDecodeError) as err:
            raise ValueError(f"{file}: cannot read the header row: {err}") from None
    if not header or all(not h.strip() for h in header):
        raise ValueError(f"{file}: empty, or no header row naming the columns")
    names = [h.strip() for h in header]
    if any(not n for n in names):
        raise ValueError(f"{file}: header row has an empty column name (column {names.index('') + 1})")
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ValueError(f"{file}: header row names {', '.join(map(repr, duplicates))} more than once")
    try:
        frame = pd.read_csv(file, dtype=str, keep_default_na=False, skipinitialspace=True, encoding="utf-8-sig")
    except (pd.errors.ParserError, UnicodeDecodeError) as err:
        raise ValueError(f"{file}: not a well-formed CSV file: {err}") from None
    frame.columns = names
    return frame


def _read_long(file: Path, columns) -> list[_Trial]:
    import pandas as pd

    if file.suffix.lower() == ".csv":
        frame = _read_csv_frame(file)
    else:
        try:
            frame = pd.read_parquet(file)
        except ImportError:
            raise ValueError(f"{file}: reading Parquet needs pyarrow (pip install pyarrow)") from None
        except Exception as err:  # pyarrow's errors have no common base class that is not Exception
            raise ValueError(f"{file}: not a readable Parquet file: {err}") from None
        frame.columns = [str(c) for c in frame.columns]
    if "trial" not in frame.columns:
        raise ValueError(f"{file}: no 'trial' column; one file holds all trials in long form, each row saying "
                         "which trial it belongs to (or give a folder with one CSV file per trial)")
    if len(frame) == 0:
        raise ValueError(f"{file}: no data rows")
    trial_ids = frame["trial"].astype(str).str.strip()
    missing = np.flatnonzero((trial_ids == "") | frame["trial"].isna().to_numpy())
    if missing.size:
        raise ValueError(f"{file}, row {missing[0] + 1}, column 'trial': empty")
    trials = []
    for name in dict.fromkeys(trial_ids):  # in order of first appearance
        rows = np.flatnonzero((trial_ids == name).to_numpy())
        part = frame.iloc[rows].drop(columns="trial")
        trials.append(_trial_from_frame(part, file, name, columns, row_numbers=rows + 1))
    return trials


def _trial_from_frame(frame, file, name, columns, *, row_offset=0, row_numbers=None) -> _Trial:
    """Data, times and label of one trial; ``row_numbers`` are the file's data-row numbers of its rows."""
    rows = np.arange(1, len(frame) + 1) + row_offset if row_numbers is None else np.asarray(row_numbers)
    available = [c for c in frame.columns if c not in RESERVED]
    if columns is None:
        data_columns = available
    else:
        absent = [c for c in columns if c not in frame.columns]
        if absent:
            raise ValueError(f"{file}: no column {', '.join(map(repr, absent))} (it has "
                             f"{', '.join(map(repr, available))})")
        data_columns = list(columns)
    where = f"{file}" if row_numbers is None else f"{file}, trial {name!r}"
    if not data_columns:
        raise ValueError(f"{where}: no data columns (only {', '.join(map(repr, frame.columns))})")
    if len(frame) < MIN_ROWS:
        raise ValueError(f"{where}: too few rows: {len(frame)}, at least {MIN_ROWS} needed")
    values = np.column_stack([_numeric(frame[c], file, c, rows) for c in data_columns])
    times = _numeric(frame["time"], file, "time", rows) if "time" in frame.columns else None
    if times is not None:
        steps = np.diff(times)
        bad = np.flatnonzero(steps <= 0)
        if bad.size:
            i = bad[0] + 1
            raise ValueError(f"{file}, row {rows[i]}, column 'time': {times[i]:g} s does not increase (previous row "
                             f"{rows[i - 1]}: {times[i - 1]:g} s)")
    label = None
    if "label" in frame.columns:
        text = frame["label"].astype(str).str.strip().to_numpy()
        changed = np.flatnonzero(text != text[0])
        if changed.size:
            raise ValueError(f"{file}, row {rows[changed[0]]}, column 'label': {text[changed[0]]!r} differs from the "
                             f"trial's first label {text[0]!r} (one label per trial)")
        if text[0] == "" or text[0].lower() == "nan":
            raise ValueError(f"{file}, row {rows[0]}, column 'label': empty")
        label = str(text[0])
    return _Trial(name=str(name), source=str(file), values=values, columns=data_columns, times=times, label=label)


def _numeric(series, file, column, rows) -> np.ndarray:
    """A column as float64; the first missing, non-numeric or non-finite value is an error naming it."""
    import pandas as pd

    numbers = pd.to_numeric(series, errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    bad = np.flatnonzero(~np.isfinite(numbers))
    if bad.size:
        i = bad[0]
        raw = series.iloc[i]
        text = "" if raw is None or (isinstance(raw, float) and math.isnan(raw)) else str(raw).strip()
        if text == "":
            what = "missing value (empty)"
        elif np.isinf(numbers[i]):
            what = f"not a finite number: {text!r}"
        elif text.lower() in ("nan", "na", "n/a", "null", "none"):
            what = f"missing value ({text})"
        else:
            what = f"not a number: {text!r}"
        raise ValueError(f"{file}, row {rows[i]}, column {column!r}: {what}")
    return numbers


def _check_same_columns(trials, columns):
    if columns is not None:
        return  # every file was checked to have the requested columns
    first = trials[0]
    for t in trials[1:]:
        if set(t.columns) != set(first.columns):
            missing = [c for c in first.columns if c not in t.columns]
            extra = [c for c in t.columns if c not in first.columns]
            raise ValueError(f"{t.source}: columns differ from {first.source}: "
                             + "; ".join(part for part in (f"missing {', '.join(map(repr, missing))}" if missing else "",
                                                           f"extra {', '.join(map(repr, extra))}" if extra else "")
                                         if part)
                             + " (pick common columns with --columns)")
        if t.columns != first.columns:  # same names, another order: use the first file's
            order = [t.columns.index(c) for c in first.columns]
            t.values, t.columns = t.values[:, order], list(first.columns)
    has_time = [t.times is not None for t in trials]
    if any(has_time) and not all(has_time):
        odd = trials[has_time.index(not has_time[0])]
        raise ValueError(f"{odd.source}: {'has' if odd.times is not None else 'has no'} 'time' column, unlike "
                         f"{first.source}")


# ------------------------------------------------------------------------------------------------- npz
def _read_npz(file: Path, columns) -> list[_Trial]:
    import zipfile

    from balero.paths import not_a_zip_archive

    kind = not_a_zip_archive(file)
    if kind is not None:
        raise ValueError(f"{file}: not a readable .npz file: it is {kind}, not an .npz archive of arrays (nor "
                         "balero's dataset file that `balero demos` writes)")
    try:
        with np.load(file, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise ValueError(f"{file}: not a readable .npz file: {err}") from None
    if "format" in arrays:
        raise ValueError(f"{file}: a balero dataset file (format {str(arrays['format'])!r}); read it with "
                         "balero.demos.load")
    names = arrays.pop("columns", None)
    labels = arrays.pop("labels", None)
    if not arrays:
        raise ValueError(f"{file}: no arrays")
    if len(arrays) == 1 and next(iter(arrays.values())).ndim == 3:
        key, stack = next(iter(arrays.items()))
        trial_arrays = {f"{key}[{n}]": stack[n] for n in range(stack.shape[0])}
    else:
        trial_arrays = arrays
    widths = set()
    for key, a in trial_arrays.items():
        if a.ndim != 2:
            raise ValueError(f"{file}, array {key!r}: shape {a.shape}; expected (T, D) per trial, or a single "
                             "(N, T, D) array")
        if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
            raise ValueError(f"{file}, array {key!r}: dtype {a.dtype} is not real numbers")
        widths.add(a.shape[1])
    if len(widths) > 1:
        first = next(iter(trial_arrays))
        odd = next(k for k, a in trial_arrays.items() if a.shape[1] != trial_arrays[first].shape[1])
        raise ValueError(f"{file}, array {odd!r}: {trial_arrays[odd].shape[1]} columns, but {first!r} has "
                         f"{trial_arrays[first].shape[1]}")
    width = widths.pop()
    if names is None:
        names = [f"x{d}" for d in range(width)]
    else:
        names = [str(n) for n in np.atleast_1d(names)]
        if len(names) != width:
            raise ValueError(f"{file}, array 'columns': {len(names)} names for {width} columns")
    if labels is not None:
        labels = np.atleast_1d(labels)
        if labels.shape != (len(trial_arrays),):
            raise ValueError(f"{file}, array 'labels': shape {labels.shape}, expected ({len(trial_arrays)},), one "
                             "label per trial")
    if columns is not None:
        absent = [c for c in columns if c not in names]
        if absent:
            raise ValueError(f"{file}: no column {', '.join(map(repr, absent))} (it has {', '.join(map(repr, names))}"
                             "; name them with a 'columns' array)")
        pick = [names.index(c) for c in columns]
    else:
        pick = list(range(width))
    trials = []
    for n, (key, a) in enumerate(trial_arrays.items()):
        values = np.asarray(a, dtype=float)[:, pick]
        if len(values) < MIN_ROWS:
            raise ValueError(f"{file}, array {key!r}: too few rows: {len(values)}, at least {MIN_ROWS} needed")
        bad = np.argwhere(~np.isfinite(values))
        if bad.size:
            row, col = bad[0]
            raise ValueError(f"{file}, array {key!r}, row {row + 1}, column {names[pick[col]]!r}: "
                             f"{'missing value (NaN)' if np.isnan(values[row, col]) else 'not a finite number'}")
        trials.append(_Trial(name=key, source=str(file), values=values, columns=[names[i] for i in pick], times=None,
                             label=None if labels is None else str(labels[n])))
    return trials


# --------------------------------------------------------------------------------------------- assembly
def _assemble(trials, sample_rate, estimate_velocities) -> Recordings:
    with_time = [t for t in trials if t.times is not None]
    if with_time:
        # rounded to 6 decimals: times written to the millisecond give 99.99999999999991 Hz, not 100 Hz
        rate = sample_rate or round(1.0 / float(np.median(np.concatenate([np.diff(t.times) for t in with_time]))), 6)
    else:
        rate = float(sample_rate or DEFAULT_SAMPLE_RATE)
    sequences, resampled = [], []
    for t in trials:
        values = t.values
        if t.times is not None and not _uniform(t.times, rate):
            values = _resample(t.times, values, rate)
            resampled.append(t.name)
            if len(values) < MIN_ROWS:
                raise ValueError(f"{t.source}, trial {t.name!r}: too few samples at {rate:g} Hz: {len(values)}, "
                                 f"at least {MIN_ROWS} needed")
        sequences.append(values)
    columns = list(trials[0].columns)
    if estimate_velocities:
        window = velocity_window(rate)
        short = next((t for t, s in zip(trials, sequences) if len(s) < window), None)
        if short is not None:
            raise ValueError(f"{short.source}, trial {short.name!r}: too few rows to estimate velocities: "
                             f"{len(sequences[trials.index(short)])}, the {window}-sample window needs {window}")
        sequences = [np.hstack([s, savgol_velocities(s, rate)]) for s in sequences]
        columns += [velocity_name(c) for c in columns]
        clash = sorted({c for c in columns if columns.count(c) > 1})
        if clash:
            raise ValueError(f"--estimate-velocities would add {', '.join(map(repr, clash))}, already a data column")
    labels, label_names = _label_codes([t.label for t in trials], trials)
    return Recordings(sequences=sequences, columns=tuple(columns), sample_rate=float(rate),
                      trial_names=[t.name for t in trials], sources=[t.source for t in trials], labels=labels,
                      label_names=label_names, resampled=resampled)


def _uniform(times, rate) -> bool:
    return bool(np.all(np.abs(np.diff(times) * rate - 1.0) <= UNIFORM_TOLERANCE))


def _resample(times, values, rate) -> np.ndarray:
    """Linear interpolation of ``values`` (T, D) at ``times[0] + k / rate`` up to ``times[-1]``."""
    n = int(math.floor((times[-1] - times[0]) * rate + 1e-9)) + 1
    grid = times[0] + np.arange(n) / rate
    return np.column_stack([np.interp(grid, times, values[:, d]) for d in range(values.shape[1])])


def velocity_window(rate: float) -> int:
    """Savitzky-Golay window (samples, odd, >= 5) of :data:`VELOCITY_WINDOW_SECONDS` at ``rate`` (Hz)."""
    return max(5, 2 * int(round((VELOCITY_WINDOW_SECONDS * rate - 1.0) / 2.0)) + 1)


def savgol_velocities(values: np.ndarray, rate: float) -> np.ndarray:
    """Savitzky-Golay first derivative (T, D), in units per second, of ``values`` (T, D) sampled at ``rate`` Hz."""
    from scipy.signal import savgol_filter

    return savgol_filter(values, velocity_window(rate), VELOCITY_ORDER, deriv=1, delta=1.0 / rate, axis=0)


def velocity_name(column: str) -> str:
    """``q_<j>`` -> ``v_<j>``, any other ``c`` -> ``v_<c>``."""
    return "v_" + (column[2:] if column.startswith("q_") else column)


def velocity_columns(columns) -> list[int]:
    """Indices of the columns named as the velocity of another column (``v_<j>`` beside ``q_<j>``, or ``v_<c>``
    beside ``c``): the ``velocity_columns`` of the learner (``BayesianLGSSMMixture``)."""
    names = list(columns)
    derived = {velocity_name(name) for name in names}
    return [i for i, name in enumerate(names) if name in derived]


def _label_codes(labels, trials):
    if all(label is None for label in labels):
        return None, []
    if any(label is None for label in labels):
        odd = trials[labels.index(None)]
        raise ValueError(f"{odd.source}: no 'label' column, unlike other trials (label every trial or none)")
    try:
        names = sorted(set(labels), key=lambda s: (float(s), s))
    except ValueError:
        names = sorted(set(labels))
    code = {name: k for k, name in enumerate(names)}
    return np.array([code[label] for label in labels], dtype=int), names


# ----------------------------------------------------------------------------------------- what uses them
def load_training_data(path, *, columns=None, sample_rate=None, estimate_velocities=False):
    """What ``balero learn`` and ``balero run --data`` read: balero's dataset file, or plain recordings.

    Args:
        path: a balero dataset ``.npz`` (``balero.demos.dataset``), or any format of :func:`load_recordings`.
        columns, sample_rate, estimate_velocities: as :func:`load_recordings`; for plain recordings only.

    Returns:
        A ``balero.demos.Demonstrations`` for a dataset file, else a :class:`Recordings`.

    Raises:
        FileNotFoundError: nothing at ``path``.
        ValueError: as :func:`load_recordings`, or recording options given with a dataset file.
    """
    path = Path(path)
    if path.is_file() and path.suffix.lower() == ".npz" and _is_balero_dataset(path):
        given = [flag for flag, value in (("--columns", columns), ("--sample-rate", sample_rate),
                                          ("--estimate-velocities", estimate_velocities or None)) if value is not None]
        if given:
            raise ValueError(f"{path} is a balero dataset file (14 columns at its own rate); "
                             f"{', '.join(given)} apply to plain recordings only")
        from balero import demos

        return demos.load(path)
    return load_recordings(path, columns=columns, sample_rate=sample_rate, estimate_velocities=estimate_velocities)


def _is_balero_dataset(path: Path) -> bool:
    import zipfile

    try:
        with np.load(path, allow_pickle=False) as z:
            return "format" in z.files
    except (OSError, ValueError, zipfile.BadZipFile, EOFError):
        return False  # load_recordings reports what is wrong with it


def missing_arm_columns(columns) -> str | None:
    """None when ``columns`` are balero's arm's 14 in its order, else a sentence saying what is missing.

    The arm executes 7 joint angles (rad) then 7 joint velocities (rad/s), SARCOS order:
    ``balero.arm.OBS_NAMES``.
    """
    columns = tuple(columns)
    if columns == OBS_NAMES:
        return None
    missing = [c for c in OBS_NAMES if c not in columns]
    extra = [c for c in columns if c not in OBS_NAMES]
    if missing or extra:
        parts = ([f"missing {', '.join(missing)}"] if missing else []) + \
                ([f"not the arm's: {', '.join(extra)}"] if extra else [])
        detail = "; ".join(parts)
    else:
        detail = f"the arm's columns in another order ({', '.join(columns)})"
    return (f"balero's arm executes 14 columns, {', '.join(OBS_NAMES)} (7 angles in rad, then 7 velocities in "
            f"rad/s, SARCOS order); these are {len(columns)}: {detail}")
