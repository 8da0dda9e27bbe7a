"""Plain recordings in (balero.recordings): the CSV folder, long-form CSV/Parquet and npz readers read back what
was written, and refuse bad files naming the file, row, column and value."""

import numpy as np
import pytest

from balero.recordings import (
    DEFAULT_SAMPLE_RATE,
    load_recordings,
    load_training_data,
    missing_arm_columns,
    velocity_window,
)


def trials(n=3, columns=3, seed=0):
    """``n`` trials of different lengths, (T_i, columns) floats."""
    rng = np.random.default_rng(seed)
    return [rng.standard_normal((20 + 3 * i, columns)) for i in range(n)]


def write_csv(path, header, rows):
    path.write_text(",".join(header) + "\n" + "".join(",".join(map(str, r)) + "\n" for r in rows))
    return path


def write_folder(folder, arrays, names=("a", "b", "c"), rate=None, labels=None):
    folder.mkdir(exist_ok=True)
    for i, x in enumerate(arrays):
        header = (["time"] if rate else []) + list(names) + (["label"] if labels else [])
        rows = []
        for t, row in enumerate(x):
            rows.append(([repr(t / rate)] if rate else []) + [repr(float(v)) for v in row]
                        + ([labels[i]] if labels else []))
        write_csv(folder / f"trial{i:02d}.csv", header, rows)
    return folder


# ------------------------------------------------------------------------------------------- round trips
def test_csv_folder_round_trip_without_time_uses_the_default_rate(tmp_path):
    arrays = trials()
    rec = load_recordings(write_folder(tmp_path / "csv", arrays))
    assert rec.columns == ("a", "b", "c") and rec.sample_rate == DEFAULT_SAMPLE_RATE == 200.0
    assert rec.trial_names == ["trial00", "trial01", "trial02"]
    assert [p.endswith(f"trial0{i}.csv") for i, p in enumerate(rec.sources)] == [True] * 3
    assert rec.labels is None and rec.resampled == []
    for got, want in zip(rec.sequences, arrays):
        np.testing.assert_array_equal(got, want)
    assert load_recordings(tmp_path / "csv", sample_rate=50.0).sample_rate == 50.0


def test_csv_folder_with_uniform_time_and_labels(tmp_path):
    arrays = trials()
    folder = write_folder(tmp_path / "csv", arrays, rate=100.0, labels=["swing", "flick", "swing"])
    rec = load_recordings(folder)
    assert rec.sample_rate == 100.0 and rec.resampled == []
    assert rec.label_names == ["flick", "swing"] and rec.labels.tolist() == [1, 0, 1]
    for got, want in zip(rec.sequences, arrays):
        np.testing.assert_array_equal(got, want)


def test_columns_choose_and_order(tmp_path):
    arrays = trials()
    rec = load_recordings(write_folder(tmp_path / "csv", arrays), columns=["c", "a"])
    assert rec.columns == ("c", "a")
    np.testing.assert_array_equal(rec.sequences[1], arrays[1][:, [2, 0]])


def test_files_with_the_same_columns_in_another_order_line_up(tmp_path):
    folder = tmp_path / "csv"
    folder.mkdir()
    write_csv(folder / "1.csv", ["a", "b"], [[1, 2], [3, 4], [5, 6]])
    write_csv(folder / "2.csv", ["b", "a"], [[20, 10], [40, 30], [60, 50]])
    rec = load_recordings(folder)
    np.testing.assert_array_equal(rec.sequences[1], [[10, 20], [30, 40], [50, 60]])


def test_irregular_time_is_resampled_linearly_at_the_median_rate(tmp_path):
    folder = tmp_path / "csv"
    folder.mkdir()
    # steps of 10 ms with one 30 ms gap: median rate 100 Hz; a linear signal is reproduced exactly
    times = np.r_[np.arange(0, 10) * 0.01, 0.12, 0.13, 0.14]
    write_csv(folder / "irregular.csv", ["time", "x"], [[repr(float(t)), repr(float(2.0 * t + 1.0))] for t in times])
    write_csv(folder / "regular.csv", ["time", "x"], [[repr(float(t)), repr(float(-t))] for t in np.arange(8) * 0.01])
    rec = load_recordings(folder)
    assert rec.sample_rate == 100.0 and rec.resampled == ["irregular"]
    grid = np.arange(15) * 0.01
    np.testing.assert_allclose(rec.sequences[0][:, 0], 2.0 * grid + 1.0, atol=1e-12)
    np.testing.assert_array_equal(rec.sequences[1][:, 0], -np.arange(8) * 0.01)
    # an explicit rate resamples every trial to it
    rec50 = load_recordings(folder, sample_rate=50.0)
    assert rec50.resampled == ["irregular", "regular"] and len(rec50.sequences[0]) == 8


def test_long_form_csv_round_trip(tmp_path):
    arrays = trials()
    rows = [[f"T{i}", "lab" + str(i % 2)] + [repr(float(v)) for v in row] for i, x in enumerate(arrays) for row in x]
    rec = load_recordings(write_csv(tmp_path / "long.csv", ["trial", "label", "a", "b", "c"], rows))
    assert rec.trial_names == ["T0", "T1", "T2"] and rec.labels.tolist() == [0, 1, 0]
    for got, want in zip(rec.sequences, arrays):
        np.testing.assert_array_equal(got, want)


def test_long_form_parquet_round_trip(tmp_path):
    import pandas as pd
    import pyarrow  # noqa: F401  (a test dependency: a missing one must fail, not skip)

    arrays = trials(columns=2)
    frame = pd.DataFrame([{"trial": i, "time": t / 200.0, "x": row[0], "y": row[1], "label": 7 + i % 2}
                          for i, x in enumerate(arrays) for t, row in enumerate(x)])
    frame.to_parquet(tmp_path / "long.parquet")
    rec = load_recordings(tmp_path / "long.parquet")
    assert rec.columns == ("x", "y") and rec.sample_rate == 200.0 and rec.trial_names == ["0", "1", "2"]
    assert rec.label_names == ["7", "8"] and rec.labels.tolist() == [0, 1, 0]
    for got, want in zip(rec.sequences, arrays):
        np.testing.assert_array_equal(got, want)


def test_npz_one_array_per_trial_and_one_stacked_array(tmp_path):
    arrays = trials()
    np.savez(tmp_path / "trials.npz", first=arrays[0], second=arrays[1], columns=np.array(["u", "v", "w"]),
             labels=np.array([3, 1]))
    rec = load_recordings(tmp_path / "trials.npz", columns=["w", "u"])
    assert rec.trial_names == ["first", "second"] and rec.columns == ("w", "u")
    assert rec.label_names == ["1", "3"] and rec.labels.tolist() == [1, 0]
    np.testing.assert_array_equal(rec.sequences[1], arrays[1][:, [2, 0]])
    stack = np.stack([a[:20] for a in arrays])
    np.savez(tmp_path / "stack.npz", stack)
    rec = load_recordings(tmp_path / "stack.npz", sample_rate=120.0)
    assert len(rec) == 3 and rec.columns == ("x0", "x1", "x2") and rec.sample_rate == 120.0
    np.testing.assert_array_equal(rec.sequences[2], stack[2])


def test_estimated_velocities_are_the_presenters(tmp_path):
    from balero.demos.recording import estimate_velocities

    t = np.arange(60) / 200.0
    angles = np.column_stack([np.sin((j + 1) * 1.0 * t) for j in range(7)])
    names = [f"q_{j}" for j in ("sfe", "saa", "hr", "eb", "wr", "wfe", "waa")]
    folder = write_folder(tmp_path / "csv", [angles], names=names)
    rec = load_recordings(folder, estimate_velocities=True)
    assert missing_arm_columns(rec.columns) is None  # q_j -> v_j: the arm's 14 columns
    np.testing.assert_allclose(rec.sequences[0][:, 7:], estimate_velocities(angles), atol=1e-12)
    # and they are the derivative (interior, where the window is inside the trial)
    np.testing.assert_allclose(rec.sequences[0][10:-10, 7:], np.arange(1, 8) * np.cos(
        np.outer(t[10:-10], np.arange(1, 8))), atol=0.05)  # the window's bias: 0.4 % at 7 rad/s
    assert velocity_window(200.0) == 11 and velocity_window(100.0) == 5 and velocity_window(1000.0) == 55


def test_balero_dataset_files_still_load_and_refuse_recording_options(tmp_path):
    from balero import demos

    dataset = load_training_data(demos.default_path())
    assert isinstance(dataset, demos.Demonstrations)
    with pytest.raises(ValueError, match="--columns apply to plain recordings only"):
        load_training_data(demos.default_path(), columns=["q_sfe"])


def test_missing_arm_columns_says_what_is_missing():
    from balero.library import OBS_NAMES

    assert missing_arm_columns(OBS_NAMES) is None
    message = missing_arm_columns(["q_sfe", "x"])
    assert "missing q_saa" in message and "v_waa" in message and "not the arm's: x" in message
    assert "another order" in missing_arm_columns(OBS_NAMES[::-1])


# ------------------------------------------------------------------------------------------- bad files
def bad_folder(tmp_path, second_rows, header=("time", "a", "b")):
    folder = tmp_path / "csv"
    folder.mkdir()
    write_csv(folder / "a_good.csv", ["time", "a", "b"], [[0.0, 1, 2], [0.01, 3, 4], [0.02, 5, 6]])
    write_csv(folder / "b_bad.csv", list(header), second_rows)
    return folder


def refuse(path, *needles, **options):
    with pytest.raises(ValueError) as info:
        load_recordings(path, **options)
    message = str(info.value)
    for needle in needles:
        assert needle in message, f"{needle!r} not in {message!r}"
    return message


def test_a_missing_value_names_file_row_and_column(tmp_path):
    folder = bad_folder(tmp_path, [[0.0, 1, 2], [0.01, "", 4], [0.02, 5, 6]])
    refuse(folder, "bad.csv, row 2, column 'a': missing value (empty)")


def test_nan_names_file_row_and_column(tmp_path):
    folder = bad_folder(tmp_path, [[0.0, 1, 2], [0.01, 3, 4], [0.02, 5, "NaN"]])
    refuse(folder, "bad.csv, row 3, column 'b': missing value (NaN)")


def test_a_non_numeric_value_names_file_row_column_and_value(tmp_path):
    folder = bad_folder(tmp_path, [[0.0, 1, 2], [0.01, "abc", 4], [0.02, 5, 6]])
    refuse(folder, "bad.csv, row 2, column 'a': not a number: 'abc'")
    (folder / "b_bad.csv").write_text("time,a,b\n0,1,2\n0.01,inf,4\n0.02,5,6\n")
    refuse(folder, "bad.csv, row 2, column 'a': not a finite number: 'inf'")


def test_too_few_rows_is_refused(tmp_path):
    folder = bad_folder(tmp_path, [[0.0, 1, 2], [0.01, 3, 4]])
    refuse(folder, "bad.csv", "too few rows: 2, at least 3")
    (folder / "b_bad.csv").write_text("")
    refuse(folder, "bad.csv: empty, or no header row")


def test_too_few_rows_for_the_velocity_window_is_refused(tmp_path):
    folder = bad_folder(tmp_path, [[0.0, 1, 2], [0.01, 3, 4], [0.02, 5, 6]])
    refuse(folder, "a_good.csv", "too few rows to estimate velocities: 3, the 5-sample window", estimate_velocities=True)


def test_mismatched_columns_between_files_are_named(tmp_path):
    folder = bad_folder(tmp_path, [[0.0, 1, 2], [0.01, 3, 4], [0.02, 5, 6]], header=("time", "a", "z"))
    refuse(folder, "bad.csv: columns differ from", "good.csv", "missing 'b'", "extra 'z'")
    refuse(folder, "a_good.csv: no column 'z'", columns=["a", "z"])
    np.testing.assert_array_equal(load_recordings(folder, columns=["a"]).sequences[0][:, 0], [1, 3, 5])


def test_non_increasing_time_names_the_row(tmp_path):
    folder = bad_folder(tmp_path, [[0.0, 1, 2], [0.01, 3, 4], [0.01, 5, 6], [0.03, 7, 8]])
    refuse(folder, "bad.csv, row 3, column 'time': 0.01 s does not increase (previous row 2: 0.01 s)")


def test_a_label_that_changes_within_a_trial_is_refused(tmp_path):
    rows = [["T0", "x", 1], ["T0", "x", 2], ["T0", "y", 3]]
    refuse(write_csv(tmp_path / "long.csv", ["trial", "label", "a"], rows),
           "long.csv, row 3, column 'label': 'y' differs from the trial's first label 'x'")


def test_long_form_rows_are_numbered_in_the_file(tmp_path):
    rows = [["A", 1], ["B", 1], ["A", 2], ["B", "oops"], ["A", 3], ["B", 3]]
    refuse(write_csv(tmp_path / "long.csv", ["trial", "a"], rows), "long.csv, row 4, column 'a': not a number: 'oops'",
           interleaved_trials=True)
    refuse(write_csv(tmp_path / "wide.csv", ["a"], [[1], [2], [3]]), "wide.csv: no 'trial' column")


def test_bad_npz_files_name_the_array_row_and_column(tmp_path):
    x = np.zeros((5, 2))
    x[3, 1] = np.nan
    np.savez(tmp_path / "nan.npz", good=np.zeros((5, 2)), bad=x)
    refuse(tmp_path / "nan.npz", "nan.npz, array 'bad', row 4, column 'x1': missing value (NaN)")
    np.savez(tmp_path / "widths.npz", a=np.zeros((5, 2)), b=np.zeros((5, 3)))
    refuse(tmp_path / "widths.npz", "widths.npz, array 'b': 3 columns, but 'a' has 2")
    np.savez(tmp_path / "short.npz", a=np.zeros((2, 2)))
    refuse(tmp_path / "short.npz", "short.npz, array 'a': too few rows: 2")
    np.savez(tmp_path / "text.npz", a=np.array([["x", "y"]] * 4))
    refuse(tmp_path / "text.npz", "text.npz, array 'a': dtype <U1 is not real numbers")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    refuse(tmp_path / "junk.npz", "junk.npz: not a readable .npz file")


def test_other_paths_are_refused_clearly(tmp_path):
    (tmp_path / "empty").mkdir()
    refuse(tmp_path / "empty", "no .csv files in this folder")
    (tmp_path / "data.txt").write_text("1 2 3")
    refuse(tmp_path / "data.txt", "data.txt: not a format balero reads")
    with pytest.raises(FileNotFoundError, match="no recordings at"):
        load_recordings(tmp_path / "nothing")
    refuse(write_csv(tmp_path / "dup.csv", ["trial", "a", "a"], [["T", 1, 2]] * 3), "header row names 'a' more than once")
    refuse(tmp_path / "empty", "--columns cannot pick 'time'", columns=["time"])


def test_velocity_columns_are_the_columns_named_as_another_ones_velocity():
    from balero.arm import OBS_NAMES
    from balero.recordings import velocity_columns

    assert velocity_columns(OBS_NAMES) == list(range(7, 14))
    assert velocity_columns(["x", "v_y", "q_y", "v_x", "v_z"]) == [1, 3]  # v_z has no z beside it
    assert velocity_columns(["a", "b"]) == []


# ------------------------------------------------------------- issue 21: read as meant, or refused
def test_a_row_with_more_fields_than_the_header_is_refused_not_shifted(tmp_path):
    (tmp_path / "csv").mkdir()
    rows = [[i, 2 * i, 3 * i] for i in range(5)]
    refuse(write_csv(tmp_path / "csv" / "t.csv", ["a", "b"], rows), "t.csv, row 1: 3 fields, but the header row "
           "names 2 columns")
    write_csv(tmp_path / "csv" / "t.csv", ["a", "b", "c"], rows[:2] + [[7, 8]] + rows[3:])
    refuse(tmp_path / "csv", "t.csv, row 3: 2 fields, but the header row names 3 columns")


def test_semicolons_with_decimal_commas_are_read_as_meant(tmp_path):
    (tmp_path / "csv").mkdir()
    (tmp_path / "csv" / "t.csv").write_text("time;a;b\n" + "".join(f"0,{i:02d};{i},5;-{i},25\n" for i in range(6)))
    rec = load_recordings(tmp_path / "csv")
    assert rec.columns == ("a", "b") and rec.sample_rate == 100.0
    np.testing.assert_array_equal(rec.sequences[0], [[i + 0.5, -i - 0.25] for i in range(6)])
    (tmp_path / "csv" / "t.csv").write_text("a\tb\n1.5\t2\n3\t4,5\n5\t6\n")
    refuse(tmp_path / "csv", "row 2, column 'b': '4,5' has a decimal comma, but row 1, column 'a': '1.5' a decimal "
           "point")
    (tmp_path / "csv" / "t.csv").write_text("a;b,c\n1;2\n3;4\n5;6\n")
    refuse(tmp_path / "csv", "t.csv: the header row holds both ',' and ';'")


def test_nul_and_non_utf8_bytes_are_refused_where_they_are(tmp_path):
    (tmp_path / "csv").mkdir()
    file = tmp_path / "csv" / "t.csv"
    file.write_bytes(b"a,b\n1,2\n3.\x0075,4\n5,6\n")
    refuse(tmp_path / "csv", "t.csv, row 2, column 'a': a NUL byte")
    file.write_bytes(b"a,b\n1,2\n3,4\n5,6\n" + b"\x00" * 64)  # a crash-zeroed tail
    refuse(tmp_path / "csv", "t.csv, row 4, column 'a': a NUL byte")
    file.write_bytes("a,b\n1,2\n3,4\n5,caf\xe9\n".encode("latin-1"))
    refuse(tmp_path / "csv", "t.csv, row 3, column 'b': byte 0xE9 is not UTF-8")
    file.write_bytes("a,\xe9\n1,2\n3,4\n5,6\n".encode("latin-1"))
    refuse(tmp_path / "csv", "t.csv, header row, column 2: byte 0xE9 is not UTF-8")


def test_rows_are_counted_in_the_file_blank_lines_included(tmp_path):
    (tmp_path / "csv").mkdir()
    (tmp_path / "csv" / "t.csv").write_text("a,b\n1,2\n\n3,4\n\n5,x\n")
    refuse(tmp_path / "csv", "t.csv, row 5, column 'b': not a number: 'x'")
    (tmp_path / "csv" / "t.csv").write_text("\ufeffa,b\r\n1,2\r\n\r\n3,4\r\n5,6\r\n\r\n")
    np.testing.assert_array_equal(load_recordings(tmp_path / "csv").sequences[0], [[1, 2], [3, 4], [5, 6]])


def test_time_columns_of_datetime_and_timedelta_type_are_seconds(tmp_path):
    import pandas as pd

    stamps = pd.Timestamp("2024-05-01 12:00") + pd.to_timedelta(np.arange(30) * 10, unit="ms")
    x = np.sin(np.arange(30.0))
    for name, time in (("dt", stamps), ("tz", stamps.tz_localize("Europe/Berlin")),
                       ("td", pd.to_timedelta(np.arange(30) * 10, unit="ms"))):
        pd.DataFrame({"trial": 1, "time": time, "a": x}).to_parquet(tmp_path / f"{name}.parquet")
        rec = load_recordings(tmp_path / f"{name}.parquet")
        assert rec.sample_rate == 100.0 and rec.resampled == []
        np.testing.assert_array_equal(rec.sequences[0][:, 0], x)
    write_csv(tmp_path / "iso.csv", ["trial", "time", "a"],
              [["T", f"2024-05-01T12:00:00.{5 * i:03d}", i] for i in range(8)])
    assert load_recordings(tmp_path / "iso.csv").sample_rate == 200.0
    pd.DataFrame({"trial": 1, "time": [True, False, True], "a": [1.0, 2, 3]}).to_parquet(tmp_path / "b.parquet")
    refuse(tmp_path / "b.parquet", "b.parquet, column 'time': values of type bool")
    pd.DataFrame({"trial": 1, "time": np.arange(30) * 10_000_000, "a": x}).to_parquet(tmp_path / "ns.parquet")
    refuse(tmp_path / "ns.parquet", "ns.parquet: the 'time' column gives 1e-07 Hz", "are the times in seconds?")


def test_a_clock_jump_is_refused_with_its_row(tmp_path):
    times = np.arange(30) / 10.0
    times[15:] += 1000.0
    (tmp_path / "csv").mkdir()
    write_csv(tmp_path / "csv" / "t.csv", ["time", "a"], [[repr(float(t)), i] for i, t in enumerate(times)])
    refuse(tmp_path / "csv", "t.csv, row 16, column 'time': a step of 1000.1 s after row 15",
           "more than 10 times the trial's median step 0.1 s")
    times = np.arange(30) / 10.0
    times[10] = times[9] + 0.001
    write_csv(tmp_path / "csv" / "t.csv", ["time", "a"], [[repr(float(t)), i] for i, t in enumerate(times)])
    refuse(tmp_path / "csv", "t.csv, row 11, column 'time'", "less than 1/10 of the trial's median step 0.1 s")
    times = np.arange(30) / 10.0
    times[10:] += 0.5  # a gap of 6 steps: within the rule, resampled
    write_csv(tmp_path / "csv" / "t.csv", ["time", "a"], [[repr(float(t)), i] for i, t in enumerate(times)])
    assert load_recordings(tmp_path / "csv").resampled == ["t"]


def test_resampling_to_many_times_the_frames_is_refused(tmp_path):
    folder = write_folder(tmp_path / "csv", trials(), rate=200.0)
    refuse(folder, "trial00.csv, trial 'trial00': resampling its 20 rows to 1e+06 Hz would make 95,001 frames, more "
           "than 10 times as many", sample_rate=1e6)
    assert len(load_recordings(folder, sample_rate=1000.0).sequences[0]) == 96  # 4.75x: allowed
    for rate in (1e-300, 2e6, 0.0, float("nan")):
        refuse(folder, "--sample-rate must be a number of Hz from 0.001 to 1e+06", sample_rate=rate)


def test_long_form_trials_must_be_contiguous_unless_told(tmp_path):
    session = [["x", i] for i in range(4)] + [["y", i] for i in range(4)]
    file = write_csv(tmp_path / "long.csv", ["trial", "a"], session + session)
    refuse(file, "long.csv, row 9, column 'trial': trial 'x' again, after trial 'y' (its rows 1-4 came before)",
           "--interleaved-trials")
    rec = load_recordings(file, interleaved_trials=True)
    assert rec.trial_names == ["x", "y"] and [len(s) for s in rec.sequences] == [8, 8]
    file.write_text("trial,a\n" + "".join(f"x,{i}\n" for i in range(4)) + "trial,a\n" + "".join(f"y,{i}\n"
                                                                                              for i in range(4)))
    refuse(file, "long.csv, row 5: the header row again")


def test_links_that_do_not_resolve_are_named(tmp_path):
    import os

    folder = write_folder(tmp_path / "csv", trials(1))
    os.symlink(tmp_path / "nowhere.csv", folder / "trial01.csv")
    refuse(folder, "trial01.csv: a link that does not resolve")
    os.unlink(folder / "trial01.csv")
    os.symlink(folder / "loop.csv", folder / "loop.csv")
    refuse(folder, "loop.csv: a link that does not resolve")
    os.unlink(folder / "loop.csv")
    (folder / "sub.csv").mkdir()
    refuse(folder, "sub.csv: not a file")
    os.symlink(tmp_path / "nothing", tmp_path / "dangling")
    with pytest.raises(FileNotFoundError, match="a link that does not resolve"):
        load_recordings(tmp_path / "dangling")


def test_an_io_error_names_the_file(tmp_path, monkeypatch):
    from pathlib import Path

    folder = write_folder(tmp_path / "csv", trials(1))

    def failing(self):
        raise OSError(5, "Input/output error")
    monkeypatch.setattr(Path, "read_bytes", failing)
    refuse(folder, "trial00.csv: cannot read it: Input/output error")


def test_npz_files_of_any_make_are_read_or_refused(tmp_path):
    import zipfile

    np.save(tmp_path / "one.npy", np.zeros((5, 3)))
    (tmp_path / "one.npy").rename(tmp_path / "one.npz")
    refuse(tmp_path / "one.npz", "one.npz: not a readable .npz file: it is a single .npy array")
    with pytest.raises(ValueError, match="a single .npy array"):
        load_training_data(tmp_path / "one.npz")
    np.savez(tmp_path / "notes.npz", a=np.zeros((5, 2)))
    with zipfile.ZipFile(tmp_path / "notes.npz", "a") as archive:
        archive.writestr("notes.txt", "hello")
    refuse(tmp_path / "notes.npz", "notes.npz: member 'notes.txt' is not a numpy array")
    np.savez(tmp_path / "none.npz", x=np.zeros((0, 5, 2)))
    refuse(tmp_path / "none.npz", "none.npz, array 'x': shape (0, 5, 2) holds no trials")
    np.savez(tmp_path / "wide0.npz", x=np.zeros((5, 0)))
    refuse(tmp_path / "wide0.npz", "wide0.npz, array 'x': shape (5, 0) has no columns")
    np.savez(tmp_path / "objects.npz", x=np.array([[1, None]] * 4, dtype=object))
    message = refuse(tmp_path / "objects.npz", "objects.npz, member 'x.npy': holds Python objects")
    assert "pickle" not in message
    np.savez(tmp_path / "names.npz", x=np.zeros((4, 2)), columns=np.array([1.0, 2.0]))
    refuse(tmp_path / "names.npz", "names.npz, array 'columns'", "as strings")
