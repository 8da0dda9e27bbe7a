"""A CSV file read exactly as written, or refused naming the file, the row and the column (:func:`read_csv_table`).

What a spreadsheet or a logger exports varies; what is read never does:

* **Text**: UTF-8 (a byte-order mark is dropped). A byte that is not UTF-8 (a Latin-1 or Windows-1252 export) and
  a NUL byte (what a crash leaves in a file's unwritten tail) are refused where they are.
* **Delimiter**: the one of ``,`` ``;`` and tab that the header row holds (outside quotes); a header without any is
  one column. A header holding two of them is refused: which one separates the columns cannot be told.
* **Field counts**: every data row has as many fields as the header names columns (a row with one more would
  otherwise shift every value into the next column).
* **Decimal mark**: ``.``; with ``;`` or tab between the columns a file may use ``,`` instead (``3,75``), but not
  both: a file with both is refused, naming a value of each.
* **One header**: a data row that repeats the header row (two exports joined with ``cat``) is refused.
* **Rows**: row R is the R-th line after the header row (row 1 the first data row), counted in the file as a text
  editor counts lines, blank lines included; blank lines hold no data and are skipped (before the header too).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import re
from pathlib import Path

import numpy as np

DELIMITERS = {",": "','", ";": "';'", "\t": "tab"}
"""The column delimiters recognised, and how messages name them."""

_COMMA_NUMBER = re.compile(r"\s*[+-]?(\d+,\d*|,\d+)([eE][+-]?\d+)?\s*")
_POINT_NUMBER = re.compile(r"\s*[+-]?(\d+\.\d*|\.\d+)([eE][+-]?\d+)?\s*")


@dataclasses.dataclass
class CsvTable:
    """A CSV file as read.

    Attributes:
        names: the header row's column names, stripped of surrounding spaces.
        records: one list of ``len(names)`` strings per data row (decimal commas already turned to points).
        rows: (n_records,) int, each record's row number in the file (module docstring).
        delimiter: the column delimiter found.
        decimal: the decimal mark found (``"."`` or ``","``).
    """

    names: list
    records: list
    rows: np.ndarray
    delimiter: str
    decimal: str


def read_csv_table(file, *, text_columns=()) -> CsvTable:
    """Reads ``file`` by the rules of the module docstring.

    Args:
        file: the CSV file.
        text_columns: names of columns that hold text (labels, trial names): the decimal mark is not looked for
            there.

    Returns:
        The CsvTable.

    Raises:
        ValueError: a one-line message naming the file, the row and the column.
    """
    file = Path(file)
    try:
        raw = file.read_bytes()
    except OSError as err:
        raise ValueError(f"{file}: cannot read it: {err.strerror or err}") from None
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise ValueError(f"{file}: UTF-16 text; balero reads CSV files in UTF-8 (save or export it as UTF-8)")
    raw = raw.removeprefix(b"\xef\xbb\xbf")
    try:
        text, undecodable = raw.decode("utf-8"), False
    except UnicodeDecodeError:
        text, undecodable = raw.decode("utf-8", "surrogateescape"), True
    suspect = undecodable or "\x00" in text
    delimiter = _delimiter(file, re.split(r"\r\n|\r|\n", text, maxsplit=1)[0])
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delimiter)
    header, records, rows = None, [], []
    header_end = last_line = 0
    try:
        for fields in reader:
            start, last_line = last_line + 1, reader.line_num
            if header is None:
                if not fields or all(not f.strip() for f in fields):
                    continue  # blank lines before the header
                header, header_end = fields, last_line
                names = [h.strip() for h in header]
                first_name = names[0] if names else None
                if suspect:
                    _check_text(file, "header row", [f"column {i + 1}" for i in range(len(fields))], fields)
                continue
            if not fields or (len(fields) == 1 and not fields[0].strip()):
                continue  # a blank line
            row = start - header_end
            if suspect:
                _check_text(file, f"row {row}", [_column(header, i) for i in range(len(fields))], fields)
            if fields[0].strip() == first_name and [f.strip() for f in fields] == names:
                raise ValueError(f"{file}, row {row}: the header row again (two files joined into one? keep one "
                                 "header row, at the top)")
            if len(fields) != len(header):
                raise ValueError(f"{file}, row {row}: {len(fields)} fields, but the header row names {len(header)} "
                                 f"columns{_count_hint(fields, header, delimiter)}")
            records.append(fields)
            rows.append(row)
    except csv.Error as err:
        raise ValueError(f"{file}, row {max(last_line - header_end, 1)}: not well-formed CSV: {err}") from None
    if not header or all(not h.strip() for h in header):
        raise ValueError(f"{file}: empty, or no header row naming the columns")
    if "" in names:
        where = names.index("")
        hint = " (a row-number column exported without a name? export without the index)" if where == 0 else ""
        raise ValueError(f"{file}: header row has an empty column name (column {where + 1}){hint}")
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ValueError(f"{file}: header row names {', '.join(map(repr, duplicates))} more than once")
    decimal = "."
    if delimiter != "," and records:
        decimal = _decimal_commas(file, names, records, rows, [i for i, n in enumerate(names)
                                                              if n not in text_columns])
    return CsvTable(names=names, records=records, rows=np.asarray(rows, dtype=np.int64), delimiter=delimiter,
                    decimal=decimal)


def _delimiter(file, line: str) -> str:
    """The delimiter of the header row ``line``: the one of :data:`DELIMITERS` it holds outside quotes."""
    unquoted = re.sub(r'"[^"]*"', "", line)
    found = [d for d in DELIMITERS if d in unquoted]
    if len(found) > 1:
        raise ValueError(f"{file}: the header row holds both {' and '.join(DELIMITERS[d] for d in found)}: cannot "
                         "tell which one separates the columns (use one of them only between the column names)")
    return found[0] if found else ","


def _column(header, i) -> str:
    name = header[i].strip() if i < len(header) else ""
    return f"column {name!r}" if name else f"field {i + 1}"


def _check_text(file, where, columns, fields) -> None:
    """Refuse a NUL byte or a byte that is not UTF-8 (decoded as a surrogate escape) in ``fields``."""
    for column, field in zip(columns, fields):
        if "\x00" in field:
            raise ValueError(f"{file}, {where}, {column}: a NUL byte (\\x00) in the text, as a crash leaves in a "
                             "file's unwritten end: the file is damaged")
        bad = next((c for c in field if "\udc80" <= c <= "\udcff"), None)
        if bad is not None:
            raise ValueError(f"{file}, {where}, {column}: byte 0x{ord(bad) - 0xDC00:02X} is not UTF-8 text (a "
                             "Latin-1 or Windows-1252 export? save the file as UTF-8)")


def _count_hint(fields, header, delimiter) -> str:
    name = DELIMITERS[delimiter]
    if len(fields) > len(header) and delimiter == ",":
        return (f" separated by {name} (a value holding a comma, such as a decimal comma? then quote it, or "
                "separate the columns with ';')")
    others = [d for d in DELIMITERS if d != delimiter and any(d in f for f in fields)]
    if others:
        return f" separated by {name} (this row is separated by {DELIMITERS[others[0]]}?)"
    return f" separated by {name}"


def _decimal_commas(file, names, records, rows, numeric) -> str:
    """``","`` (and the records' decimal commas made points) when the numeric columns use a decimal comma."""
    first_comma = first_point = None
    for n, fields in enumerate(records):
        for i in numeric:
            value = fields[i]
            if first_comma is None and "," in value and _COMMA_NUMBER.fullmatch(value):
                first_comma = (n, i)
            elif first_point is None and "." in value and _POINT_NUMBER.fullmatch(value):
                first_point = (n, i)
        if first_comma is not None and first_point is not None:
            (nc, ic), (np_, ip) = first_comma, first_point
            raise ValueError(f"{file}, row {rows[nc]}, column {names[ic]!r}: {records[nc][ic]!r} has a decimal "
                             f"comma, but row {rows[np_]}, column {names[ip]!r}: {records[np_][ip]!r} a decimal point "
                             "(one decimal mark per file)")
    if first_comma is None:
        return "."
    for fields in records:
        for i in numeric:
            if "," in fields[i] and _COMMA_NUMBER.fullmatch(fields[i]):
                fields[i] = fields[i].replace(",", ".")
    return ","
