"""Plain recording files in: folders of CSV files, long-form CSV or Parquet, and ``.npz`` arrays.

``load_recordings(path)`` reads any of these into a :class:`Recordings` (the layouts and rules are in
``docs/formats.md``):

* a **folder of CSV files**, one trial per file (``*.csv``, in name order), a header row naming the columns;
* **one CSV or Parquet file in long form**, a ``trial`` column saying which trial each row belongs to;
* an **``.npz`` of arrays**, one ``(T_i, D)`` array per trial, or one ``(N, T, D)`` array.

Reserved columns: ``time`` (s; gives the sample times), ``label`` (a class per trial, for scoring only) and, in
long form, ``trial``. Every other column is data unless ``columns`` picks and orders them.

**Read exactly, or refused.** A CSV file is read by :func:`balero.csvfile.read_csv_table` (UTF-8 without NUL
bytes, the delimiter and decimal mark found from the file, every row as many fields as the header, rows counted in
the file); a folder's ``*.csv`` link that does not resolve is named; a long-form trial's rows must be contiguous
(unless ``interleaved_trials``); Parquet data columns must hold numbers; every ``.npz`` member is checked
(:func:`balero.learn.npzfile.read_npz`).

**Sample times.** Without a ``time`` column the rows are taken as uniformly sampled at ``sample_rate`` (default
:data:`DEFAULT_SAMPLE_RATE`). With one (seconds; Parquet date-times and durations, CSV ISO 8601 date-times: seconds
from the trial's first row), the times must strictly increase within a trial, every step within
:data:`MAX_STEP_RATIO` of the trial's median step either way; the rate is ``sample_rate`` if given, else 1 / (the
median time step over all trials), and must lie in :data:`SAMPLE_RATE_RANGE`. A trial whose every step is within
:data:`UNIFORM_TOLERANCE` of that period is kept as recorded; any other is resampled by linear interpolation,
per column, at ``t_0 + k / rate`` for every such time up to its last sample (linear: it never overshoots the
recorded values; a gap is bridged by a straight line), to at most :data:`MAX_RESAMPLE_FACTOR` times its rows.

**Velocities.** ``estimate_velocities=True`` appends, for each data column ``c``, its Savitzky-Golay derivative
(``scipy.signal.savgol_filter``, quadratic, ``deriv=1``) named ``v_<c>`` (``q_<j>`` becomes ``v_<j>``, so the
arm's 7 angle columns give its 14), the way the presenter's recording estimates its velocities
(``balero.demos.recording``: 11 samples at 200 Hz, a 55 ms window). At another rate the window keeps its 55 ms:
the odd number of samples nearest ``0.055 * rate``, at least 5.

Every problem is a ``ValueError`` of one line naming the file, and where it applies the row (row R = the R-th
line after the header row, blank lines included; in Parquet the R-th row), the column and the value.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
from pathlib import Path

import numpy as np

from balero.arm import OBS_NAMES
from balero.csvfile import read_csv_table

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
MAX_STEP_RATIO = 10.0
"""A ``time`` step more than this many times the trial's median step, or less than its inverse, is refused (a clock
jump, or two recordings in one trial)."""
MAX_RESAMPLE_FACTOR = 10.0
"""Resampling may give a trial at most this many times as many frames as it has rows."""
SAMPLE_RATE_RANGE = (1e-3, 1e6)
"""The sample rates (Hz) balero reads or resamples to: a millihertz to a megahertz."""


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
        """One line: trials, frames, rate, columns, labels and which trials were resampled."""
        return summary_line(self.sequences, self.sample_rate, self.columns,
                            None if self.labels is None else len(self.label_names), self.resampled)


def summary_line(sequences, sample_rate, columns, n_labels=None, resampled=()) -> str:
    """One line saying what was loaded: trials, frames (per trial and in seconds), rate, columns, labels and the
    resampled trials (what ``balero learn`` prints before it learns).

    Args:
        sequences: N arrays (T_i, D).
        sample_rate: (Hz).
        columns: the D column names.
        n_labels: how many distinct labels, or None without labels.
        resampled: names of the trials resampled to ``sample_rate``.
    """
    def count(n, word):
        return f"{n:,} {word}" + ("" if n == 1 else "s")

    frames = np.array([len(s) for s in sequences])
    shown = ", ".join(columns) if len(columns) <= 16 else ", ".join(list(columns[:14]) + ["...", columns[-1]])
    line = (f"{count(len(frames), 'trial')}, {count(int(frames.sum()), 'frame')} ({frames.min()}-{frames.max()} per "
            f"trial, {frames.min() / sample_rate:.3g}-{frames.max() / sample_rate:.3g} s) at {sample_rate:g} Hz, "
            f"{count(len(columns), 'column')} ({shown})")
    if n_labels is not None:
        line += f", {count(n_labels, 'label')}"
    if resampled:
        names = ", ".join(list(resampled)[:5]) + (", ..." if len(resampled) > 5 else "")
        line += f"; {len(resampled)} resampled to {sample_rate:g} Hz ({names})"
    return line


# --------------------------------------------------------------------------------------------- entry point
def load_recordings(path, *, columns=None, sample_rate=None, estimate_velocities=False,
                    interleaved_trials=False) -> Recordings:
    """Reads plain recordings (see the module docstring for the formats and rules).

    Args:
        path: a folder of ``*.csv`` files, a long-form ``.csv`` or ``.parquet`` file, or an ``.npz`` file.
        columns: names of the data columns to keep, in this order; default every non-reserved column.
        sample_rate: (Hz) the rate of files without ``time``; with ``time``, the uniform rate to resample to.
        estimate_velocities: append Savitzky-Golay velocities of every data column.
        interleaved_trials: long form: a trial's rows may be interleaved with other trials' rows (read in file
            order); by default they must be contiguous, so that two sessions reusing trial names are refused
            rather than joined.

    Returns:
        The Recordings.

    Raises:
        FileNotFoundError: nothing at ``path``.
        ValueError: a format it does not read, or a problem in a file (named with its row, column and value).
    """
    path = Path(path)
    if not path.exists():
        if os.path.lexists(path):
            raise FileNotFoundError(f"no recordings at {path}: a link that does not resolve (its target is "
                                    "missing, or it loops)")
        raise FileNotFoundError(f"no recordings at {path}")
    if sample_rate is not None:
        _check_rate(sample_rate, "--sample-rate")
    columns = None if columns is None else [str(c) for c in columns]
    if columns is not None:
        _check_requested(columns)
    if path.is_dir():
        trials = _read_csv_folder(path, columns)
    elif path.suffix.lower() in (".csv", ".parquet", ".pq"):
        trials = _read_long(path, columns, interleaved_trials)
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
def _check_rate(rate, flag) -> None:
    low, high = SAMPLE_RATE_RANGE
    if isinstance(rate, bool) or not isinstance(rate, numbers.Real) or not (low <= rate <= high):
        raise ValueError(f"{flag} must be a number of Hz from {low:g} to {high:g}, got {rate!r}")


def _csv_files(folder: Path) -> list[Path]:
    """The folder's ``*.csv`` entries in name order; a link that does not resolve, or an entry that is not a
    file, is refused (never skipped without a word)."""
    try:
        entries = sorted(p for p in folder.iterdir() if p.suffix.lower() == ".csv")
    except OSError as err:
        raise ValueError(f"{folder}: cannot list the folder: {err.strerror or err}") from None
    for entry in entries:
        if not os.path.exists(entry):
            raise ValueError(f"{entry}: a link that does not resolve (its target is missing, or it loops)")
        if not entry.is_file():
            raise ValueError(f"{entry}: not a file (a folder of CSV files holds one file per trial)")
    return entries


def _read_csv_folder(folder: Path, columns) -> list[_Trial]:
    files = _csv_files(folder)
    if not files:
        raise ValueError(f"{folder}: no .csv files in this folder")
    trials = []
    for file in files:
        frame, rows = _read_csv_frame(file)
        if "trial" in frame.columns:
            raise ValueError(f"{file}: has a 'trial' column; in a folder, each file is one trial (a single "
                             "long-form file goes by its own path)")
        trials.append(_trial_from_frame(frame, file, file.stem, columns, rows, long_form=False))
    _check_same_columns(trials, columns)
    return trials


def _read_csv_frame(file: Path):
    """(the file as a DataFrame of strings, so that a bad value can be reported as written; (n_rows,) the row
    number of each, as :mod:`balero.csvfile` counts them)."""
    import pandas as pd

    table = read_csv_table(file, text_columns=("label", "trial"))
    frame = pd.DataFrame(table.records, columns=table.names, dtype=object)
    return frame, table.rows


def _read_parquet_frame(file: Path):
    import pandas as pd

    try:
        frame = pd.read_parquet(file)
    except ImportError:
        raise ValueError(f"{file}: reading Parquet needs pyarrow (pip install pyarrow)") from None
    except Exception as err:  # noqa: BLE001 (pyarrow's errors have no common base class that is not Exception)
        raise ValueError(f"{file}: not a readable Parquet file: {' '.join(str(err).split())}") from None
    if any(name is not None for name in frame.index.names):  # a named index (e.g. time) is a column of the file
        frame = frame.reset_index()
    frame.columns = [str(c) for c in frame.columns]
    names = list(frame.columns)
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ValueError(f"{file}: names the column {', '.join(map(repr, duplicates))} more than once")
    return frame.reset_index(drop=True), np.arange(1, len(frame) + 1)


def _read_long(file: Path, columns, interleaved=False) -> list[_Trial]:
    frame, file_rows = _read_csv_frame(file) if file.suffix.lower() == ".csv" else _read_parquet_frame(file)
    if "trial" not in frame.columns:
        raise ValueError(f"{file}: no 'trial' column; one file holds all trials in long form, each row saying "
                         "which trial it belongs to (or give a folder with one CSV file per trial)")
    if len(frame) == 0:
        raise ValueError(f"{file}: no data rows")
    missing = frame["trial"].isna().to_numpy()
    trial_ids = frame["trial"].astype(str).str.strip()
    missing = np.flatnonzero(missing | (trial_ids == "").to_numpy())
    if missing.size:
        raise ValueError(f"{file}, row {file_rows[missing[0]]}, column 'trial': empty")
    ids = trial_ids.to_numpy()
    if not interleaved:
        _check_contiguous(file, ids, file_rows)
    trials = []
    for name in dict.fromkeys(ids):  # in order of first appearance
        rows = np.flatnonzero(ids == name)
        part = frame.iloc[rows].drop(columns="trial")
        trials.append(_trial_from_frame(part, file, name, columns, file_rows[rows], long_form=True))
    return trials


def _check_contiguous(file, ids, rows) -> None:
    """Refuse a trial whose rows are not one block (two sessions that reuse trial names would be joined)."""
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    if len(starts) == len(set(ids)):
        return
    seen = {}
    for k, i in enumerate(starts):
        if ids[i] in seen:
            first, end = seen[ids[i]]
            before = f"row {rows[first]}" if first == end else f"rows {rows[first]}-{rows[end]}"
            raise ValueError(f"{file}, row {rows[i]}, column 'trial': trial {ids[i]!r} again, after trial "
                             f"{ids[i - 1]!r} (its {before} came before): a trial's rows must "
                             "be contiguous; two sessions reusing trial names? name them apart (or read interleaved "
                             "rows with --interleaved-trials)")
        seen[ids[i]] = (i, (starts[k + 1] if k + 1 < len(starts) else len(ids)) - 1)


def _trial_from_frame(frame, file, name, columns, rows, *, long_form) -> _Trial:
    """Data, times and label of one trial; ``rows`` are the file's row numbers of its rows."""
    rows = np.asarray(rows)
    available = [c for c in frame.columns if c not in RESERVED]
    if columns is None:
        data_columns = available
    else:
        absent = [c for c in columns if c not in frame.columns]
        if absent:
            raise ValueError(f"{file}: no column {', '.join(map(repr, absent))} (it has "
                             f"{', '.join(map(repr, available))})")
        data_columns = list(columns)
    where = f"{file}, trial {name!r}" if long_form else f"{file}"
    if not data_columns:
        raise ValueError(f"{where}: no data columns (only {', '.join(map(repr, frame.columns))})")
    if len(frame) < MIN_ROWS:
        raise ValueError(f"{where}: too few rows: {len(frame)}, at least {MIN_ROWS} needed")
    values = np.column_stack([_numeric(frame[c], file, c, rows) for c in data_columns])
    times = _times(frame["time"], file, rows) if "time" in frame.columns else None
    if times is not None:
        _check_steps(times, file, rows)
    label = None
    if "label" in frame.columns:
        if frame["label"].isna().any():
            raise ValueError(f"{file}, row {rows[np.flatnonzero(frame['label'].isna().to_numpy())[0]]}, column "
                             "'label': empty")
        text = frame["label"].astype(str).str.strip().to_numpy()
        changed = np.flatnonzero(text != text[0])
        if changed.size:
            raise ValueError(f"{file}, row {rows[changed[0]]}, column 'label': {text[changed[0]]!r} differs from the "
                             f"trial's first label {text[0]!r} (one label per trial)")
        if text[0] == "" or text[0].lower() == "nan":
            raise ValueError(f"{file}, row {rows[0]}, column 'label': empty")
        label = str(text[0])
    return _Trial(name=str(name), source=str(file), values=values, columns=data_columns, times=times, label=label)


def _check_steps(times, file, rows) -> None:
    """Strictly increasing times, every step within :data:`MAX_STEP_RATIO` of the trial's median step."""
    steps = np.diff(times)
    bad = np.flatnonzero(~(steps > 0))
    if bad.size:
        i = bad[0] + 1
        raise ValueError(f"{file}, row {rows[i]}, column 'time': {times[i]:g} s does not increase (previous row "
                         f"{rows[i - 1]}: {times[i - 1]:g} s)")
    median = float(np.median(steps))
    far = np.flatnonzero((steps > MAX_STEP_RATIO * median) | (steps * MAX_STEP_RATIO < median))
    if far.size:
        i = far[0] + 1
        how = f"more than {MAX_STEP_RATIO:g} times" if steps[i - 1] > median else f"less than 1/{MAX_STEP_RATIO:g} of"
        raise ValueError(f"{file}, row {rows[i]}, column 'time': a step of {steps[i - 1]:g} s after row {rows[i - 1]} "
                         f"({times[i - 1]:g} s to {times[i]:g} s), {how} the trial's median step {median:g} s (a clock "
                         "jump, or two recordings in one trial? cut the trial there)")


def _times(series, file, rows) -> np.ndarray:
    """A ``time`` column as seconds (T,): numbers (s), date-times or durations (seconds from the first row)."""
    import pandas as pd
    from pandas.api import types

    dtype = series.dtype
    if types.is_datetime64_any_dtype(dtype) or types.is_timedelta64_dtype(dtype):
        stamps = series
    elif types.is_bool_dtype(dtype) or not (types.is_numeric_dtype(dtype) or types.is_object_dtype(dtype)
                                           or types.is_string_dtype(dtype)):
        raise ValueError(f"{file}, column 'time': values of type {dtype}; expected seconds (numbers), date-times or "
                         "durations")
    else:
        numbers_ = _to_float(series)
        if np.all(np.isfinite(numbers_)) or types.is_numeric_dtype(dtype):
            return _numeric(series, file, "time", rows)
        text = series.astype(str).str.strip()
        if np.isfinite(numbers_).any() or not text.str.match(r"\d{4}-\d\d-\d\d").all():
            return _numeric(series, file, "time", rows)  # names the first value that is not a number
        try:
            stamps = pd.to_datetime(text, format="ISO8601", errors="coerce")
        except (TypeError, ValueError):  # e.g. date-times with different time zones
            raise ValueError(f"{file}, column 'time': date-times that cannot be put on one clock (some with a time "
                             "zone or offset, some with another or none?)") from None
        if stamps.isna().any():
            i = int(np.flatnonzero(stamps.isna().to_numpy())[0])
            raise ValueError(f"{file}, row {rows[i]}, column 'time': not a time: {text.iloc[i]!r} (seconds, or "
                             "ISO 8601 date-times such as 2024-05-01T12:00:00.005)")
    missing = np.flatnonzero(stamps.isna().to_numpy())
    if missing.size:
        raise ValueError(f"{file}, row {rows[missing[0]]}, column 'time': missing value (NaT)")
    try:
        offsets = stamps - stamps.iloc[0]
    except (TypeError, ValueError):  # e.g. date-times with and without a time zone
        raise ValueError(f"{file}, column 'time': date-times that cannot be put on one clock (some with a time zone "
                         "or offset, some with another or none?)") from None
    return (offsets.dt.total_seconds() if hasattr(offsets, "dt") else offsets.total_seconds()).to_numpy(float)


def _to_float(series) -> np.ndarray:
    """Every value as float64, NaN where it is not a number (any object a Parquet column may hold)."""
    import pandas as pd

    try:
        return pd.to_numeric(series, errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    except (TypeError, ValueError):  # values pandas cannot even try (lists, bytes): not numbers
        return np.array([float(v) if isinstance(v, (int, float, str)) and _is_number(v) else np.nan
                         for v in series], dtype=float)


def _is_number(value) -> bool:
    try:
        float(value)
    except (TypeError, ValueError):
        return False
    return True


def _numeric(series, file, column, rows) -> np.ndarray:
    """A column as float64; the first missing, non-numeric or non-finite value is an error naming it."""
    from pandas.api import types

    dtype = series.dtype
    if types.is_bool_dtype(dtype) or types.is_datetime64_any_dtype(dtype) or types.is_timedelta64_dtype(dtype) \
            or types.is_complex_dtype(dtype) or not (types.is_numeric_dtype(dtype) or types.is_object_dtype(dtype)
                                                    or types.is_string_dtype(dtype)):
        raise ValueError(f"{file}, column {column!r}: values of type {dtype}, not real numbers")
    numbers_ = _to_float(series)
    bad = np.flatnonzero(~np.isfinite(numbers_))
    if bad.size:
        i = bad[0]
        raw = series.iloc[i]
        text = "" if raw is None or (isinstance(raw, float) and math.isnan(raw)) else str(raw).strip()
        if text == "":
            what = "missing value (empty)"
        elif np.isinf(numbers_[i]):
            what = f"not a finite number: {text!r}"
        elif text.lower() in ("nan", "na", "n/a", "null", "none", "<na>"):
            what = f"missing value ({text})"
        else:
            what = f"not a number: {text!r:.60}"
        raise ValueError(f"{file}, row {rows[i]}, column {column!r}: {what}")
    return numbers_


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
    from balero.learn.npzfile import read_npz
    from balero.paths import not_a_zip_archive

    try:
        kind = not_a_zip_archive(file)
    except OSError as err:
        raise ValueError(f"{file}: cannot read it: {err.strerror or err}") from None
    if kind is not None:
        raise ValueError(f"{file}: not a readable .npz file: it is {kind}, not an .npz archive of arrays (nor "
                         "balero's dataset file that `balero demos` writes)")
    arrays = read_npz(file)  # every member a plain array, or a ValueError naming the file and the member
    if "format" in arrays:
        raise ValueError(f"{file}: a balero dataset file (format {str(arrays['format'])!r}); read it with "
                         "balero.demos.load")
    names = arrays.pop("columns", None)
    labels = arrays.pop("labels", None)
    if not arrays:
        raise ValueError(f"{file}: no arrays")
    if len(arrays) == 1 and next(iter(arrays.values())).ndim == 3:
        key, stack = next(iter(arrays.items()))
        if stack.shape[0] == 0:
            raise ValueError(f"{file}, array {key!r}: shape {stack.shape} holds no trials")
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
        if a.shape[1] == 0:
            raise ValueError(f"{file}, array {key!r}: shape {a.shape} has no columns")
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
        if names.ndim > 1 or names.dtype.kind not in "US":
            raise ValueError(f"{file}, array 'columns': shape {names.shape}, dtype {names.dtype}; expected the "
                             f"{width} column names as strings")
        names = [str(n) for n in np.atleast_1d(names)]
        if len(names) != width:
            raise ValueError(f"{file}, array 'columns': {len(names)} names for {width} columns")
    if labels is not None:
        labels = np.atleast_1d(labels)
        if labels.dtype.kind not in "biufUS" or (labels.dtype.kind == "f" and not np.all(np.isfinite(labels))):
            raise ValueError(f"{file}, array 'labels': dtype {labels.dtype}{', not finite' * (labels.dtype.kind == 'f')}"
                             "; expected integers, strings or finite numbers")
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
        with np.errstate(over="ignore"):  # float128 beyond float64: refused below as not finite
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
        step = float(np.median(np.concatenate([np.diff(t.times) for t in with_time])))
        rate = sample_rate or round(1.0 / step, 6)
        low, high = SAMPLE_RATE_RANGE
        if not low <= rate <= high:
            raise ValueError(f"{with_time[0].source}: the 'time' column gives {1.0 / step:g} Hz (median step {step:g} "
                             f"s), outside {low:g}-{high:g} Hz: are the times in seconds?")
    else:
        rate = float(sample_rate or DEFAULT_SAMPLE_RATE)
    sequences, resampled = [], []
    for t in trials:
        values = t.values
        if t.times is not None and not _uniform(t.times, rate):
            n_frames = _n_frames(t.times, rate)
            if n_frames > MAX_RESAMPLE_FACTOR * len(t.times):
                own = 1.0 / float(np.median(np.diff(t.times)))
                raise ValueError(f"{t.source}, trial {t.name!r}: resampling its {len(t.times)} rows to {rate:g} Hz "
                                 f"would make {n_frames:,} frames, more than {MAX_RESAMPLE_FACTOR:g} times as many "
                                 f"(its own rate is about {own:.6g} Hz; choose a --sample-rate nearer that)")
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


def _n_frames(times, rate) -> int:
    """How many frames ``times[0] + k / rate`` fall within the trial (up to its last sample)."""
    return int(math.floor((times[-1] - times[0]) * rate + 1e-9)) + 1


def _resample(times, values, rate) -> np.ndarray:
    """Linear interpolation of ``values`` (T, D) at ``times[0] + k / rate`` up to ``times[-1]``."""
    n = _n_frames(times, rate)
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
def load_training_data(path, *, columns=None, sample_rate=None, estimate_velocities=False,
                       interleaved_trials=False):
    """What ``balero learn`` and ``balero run --data`` read: balero's dataset file, or plain recordings.

    Args:
        path: a balero dataset ``.npz`` (``balero.demos.dataset``), or any format of :func:`load_recordings`.
        columns, sample_rate, estimate_velocities, interleaved_trials: as :func:`load_recordings`; for plain
            recordings only.

    Returns:
        A ``balero.demos.Demonstrations`` for a dataset file, else a :class:`Recordings`.

    Raises:
        FileNotFoundError: nothing at ``path``.
        ValueError: as :func:`load_recordings`, or recording options given with a dataset file.
    """
    path = Path(path)
    if path.is_file() and path.suffix.lower() == ".npz" and _is_balero_dataset(path):
        given = [flag for flag, value in (("--columns", columns), ("--sample-rate", sample_rate),
                                          ("--estimate-velocities", estimate_velocities or None),
                                          ("--interleaved-trials", interleaved_trials or None)) if value is not None]
        if given:
            raise ValueError(f"{path} is a balero dataset file (14 columns at its own rate); "
                             f"{', '.join(given)} apply to plain recordings only")
        from balero import demos

        return demos.load(path)
    return load_recordings(path, columns=columns, sample_rate=sample_rate, estimate_velocities=estimate_velocities,
                           interleaved_trials=interleaved_trials)


def _is_balero_dataset(path: Path) -> bool:
    """Whether the zip archive at ``path`` has a ``format`` member (balero's dataset file); the member list only:
    whatever else is wrong with the file, :func:`load_recordings` or ``balero.demos.load`` reports it."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as archive:
            return "format.npy" in archive.namelist()
    except (OSError, ValueError, zipfile.BadZipFile, zipfile.LargeZipFile, EOFError):
        return False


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
