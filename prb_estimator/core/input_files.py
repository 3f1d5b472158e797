"""
The validation layer for input files and output paths (no rclpy, no argparse).

Every problem with a file a user gives is one :class:`InputFileError` whose message names the
file, the line or the key, and what is wrong, in one line; the `prb` verbs print it and exit 2.
Mappings are checked against their known keys (an unknown key is refused with the known ones,
so a typo such as ``tip_forcee`` never goes unnoticed), values against their type and shape.
Outputs are written through :func:`atomic_output`: a failed or interrupted run leaves no
partial file that looks valid.
"""
from __future__ import annotations

import contextlib
import csv
import itertools
import json
import math
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import yaml


class InputFileError(ValueError):
    """A malformed input file or a bad output path; the message is one line."""

    def __init__(self, message: str):
        super().__init__(' '.join(str(message).split()))   # one line, whatever the cause said


def _read_text(path) -> str:
    p = Path(path)
    try:
        return p.read_text()
    except FileNotFoundError:
        raise InputFileError(f'{path}: no such file') from None
    except IsADirectoryError:
        raise InputFileError(f'{path}: is a directory, not a file') from None
    except UnicodeDecodeError as exc:
        raise InputFileError(
            f'{path}: not a text file ({exc.reason} at byte {exc.start})'
        ) from None
    except OSError as exc:
        raise InputFileError(f'{path}: cannot read ({exc.strerror or exc})') from None


def read_yaml(path) -> Any:
    """Return the YAML document of `path`; a syntax error names its line and column."""
    text = _read_text(path)
    try:
        return yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f':{mark.line + 1}:{mark.column + 1}' if mark is not None else ''
        raise InputFileError(
            f'{path}{where}: YAML syntax error: {exc.problem or exc.context}'
        ) from None
    except yaml.YAMLError as exc:
        raise InputFileError(f'{path}: YAML syntax error: {exc}') from None


def read_json(path) -> Any:
    """Return the JSON document of `path`; a syntax error names its line and column."""
    text = _read_text(path)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputFileError(
            f'{path}:{exc.lineno}:{exc.colno}: not valid JSON ({exc.msg})'
        ) from None


def _key(where: str, key: str) -> str:
    return f'{where}: "{key}"' if where else f'"{key}"'


def check_keys(d, known: Iterable[str], where: str, required: Iterable[str] = ()) -> dict:
    """`d` must be a mapping whose keys are all in `known` and include `required`."""
    if not isinstance(d, dict):
        raise InputFileError(f'{where}: expected a mapping of keys to values, got {type_name(d)}')
    known = list(known)
    unknown = [str(k) for k in d if k not in known]
    if unknown:
        raise InputFileError(f'{where}: unknown key(s) {", ".join(repr(k) for k in unknown)} '
                             f'(known: {", ".join(known)})')
    missing = [k for k in required if k not in d]
    if missing:
        raise InputFileError(f'{where}: missing key(s) {", ".join(repr(k) for k in missing)}')
    return d


def type_name(v) -> str:
    if v is None:
        return 'null'
    return {bool: 'a boolean', str: 'a string', list: 'a list', dict: 'a mapping', int: 'a number',
            float: 'a number'}.get(type(v), type(v).__name__)


def number(
    value, where: str, key: str, positive: bool = False, minimum: float | None = None
) -> float:
    """Return a finite real number: not a boolean, not a string."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputFileError(f'{_key(where, key)} must be a number, got {value!r}')
    v = float(value)
    if not math.isfinite(v):
        raise InputFileError(f'{_key(where, key)} must be finite, got {value!r}')
    if positive and not v > 0:
        raise InputFileError(f'{_key(where, key)} must be positive, got {value!r}')
    if minimum is not None and v < minimum:
        raise InputFileError(f'{_key(where, key)} must be at least {minimum:g}, got {value!r}')
    return v


def integer(value, where: str, key: str, minimum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise InputFileError(f'{_key(where, key)} must be an integer, got {value!r}')
    if minimum is not None and value < minimum:
        raise InputFileError(f'{_key(where, key)} must be at least {minimum}, got {value!r}')
    return int(value)


def numbers(
    value, where: str, key: str, size: int | None = None, min_size: int = 0
) -> list[float]:
    """Return a list of finite numbers, of exactly `size` entries when given."""
    if not isinstance(value, (list, tuple)):
        what = f'{size} numbers' if size else 'a list of numbers'
        raise InputFileError(f'{_key(where, key)} must be {what}, got {value!r}')
    if size is not None and len(value) != size:
        raise InputFileError(f'{_key(where, key)} must have {size} numbers, got {len(value)}')
    if len(value) < min_size:
        raise InputFileError(
            f'{_key(where, key)} needs at least {min_size} numbers, got {len(value)}'
        )
    return [number(v, where, f'{key}[{i}]') for i, v in enumerate(value)]


def mapping_list(value, where: str, key: str) -> list:
    """Return a list (possibly empty) of mappings, e.g. a scenario's contacts."""
    if not isinstance(value, list):
        raise InputFileError(f'{_key(where, key)} must be a list, got {type_name(value)}')
    for i, item in enumerate(value):
        if not isinstance(item, dict):
            raise InputFileError(
                f'{_key(where, f"{key}[{i}]")} must be a mapping, got {type_name(item)}'
            )
    return value


# -- CSV ------------------------------------------------------------------------------------------
def iter_csv_columns(path, columns, chunk_rows: int = 4096, progress=None):
    """
    Stream a CSV with a header row.

    Yields (first line number, (k, len(columns)) floats) of the named columns (any order, extra
    columns ignored), `chunk_rows` rows at a time, so memory does not grow with the file. Every
    value must be a finite number; the first bad one raises InputFileError naming the file, the
    line and the column. `progress(bytes_read)` is called after each chunk.
    """
    try:
        fh = open(path, newline='')
    except IsADirectoryError:
        raise InputFileError(f'{path}: is a directory, not a file') from None
    except FileNotFoundError:
        raise InputFileError(f'{path}: no such file') from None
    with fh:
        try:
            header = next(csv.reader([fh.readline()]), [])
        except (UnicodeDecodeError, csv.Error) as exc:
            raise InputFileError(f'{path}:1: not a CSV header ({exc})') from None
        header = [h.strip() for h in header]
        missing = [c for c in columns if c not in header]
        if missing:
            raise InputFileError(
                f'{path}: missing column(s) {", ".join(missing)} (need {",".join(columns)}; '
                f'the header has {",".join(header) or "nothing"})'
            )
        cols = [header.index(c) for c in columns]
        line = 2
        while True:
            try:
                lines = list(itertools.islice(fh, chunk_rows))
            except UnicodeDecodeError as exc:
                raise InputFileError(
                    f'{path}: not a text file after line {line} ({exc.reason})'
                ) from None
            if not lines:
                return
            data = _parse_rows(path, lines, line, cols, columns)
            if data.size:
                yield line, data
            line += len(lines)
            if progress is not None:
                progress(fh.buffer.tell() if hasattr(fh, 'buffer') else 0)


def _parse_rows(path, lines, first_line, cols, names) -> np.ndarray:
    """
    Return the columns `cols` of CSV `lines` as floats.

    The fast C parser, and on any problem a row-by-row pass that names the first bad line.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter('error')          # "empty input" and friends are problems here
            data = np.loadtxt(
                lines,
                delimiter=',',
                usecols=cols,
                ndmin=2,
                dtype=float,
                comments=None,
                quotechar='"',
            )
        if np.isfinite(data).all() and (data.shape[0] == len(lines)
                                        or data.shape[0] == sum(1 for t in lines if t.strip())):
            return data
    except (ValueError, UserWarning):
        pass
    rows = []
    for k, row in enumerate(csv.reader(lines)):
        where = f'{path}:{first_line + k}'
        if not row or (len(row) == 1 and not row[0].strip()):
            continue                                 # blank lines are no rows (as csv.DictReader)
        if len(row) <= max(cols):
            raise InputFileError(
                f'{where}: {len(row)} value(s), but the header has column '
                f'{names[int(np.argmax(cols))]!r} '
                f'at position {max(cols) + 1}'
            )
        vals = []
        for c, n in zip(cols, names):
            try:
                v = float(row[c])
            except ValueError:
                raise InputFileError(
                    f'{where}: not a number in column {n!r}: {row[c]!r}'
                ) from None
            if not np.isfinite(v):
                raise InputFileError(f'{where}: not a finite number in column {n!r}: {row[c]!r}')
            vals.append(v)
        rows.append(vals)
    return np.array(rows, dtype=float).reshape(-1, len(cols))


# -- outputs --------------------------------------------------------------------------------------
def check_output_path(path) -> Path:
    """`path` can be written as a file: not a directory, its parent not a file."""
    p = Path(path)
    if str(path) == '' or p.is_dir():
        raise InputFileError(f'{path}: --out names a directory; give a file name')
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputFileError(f'{path}: {parent} is a file, not a directory')
            if not os.access(parent, os.W_OK):
                raise InputFileError(f'{path}: cannot write in {parent} (permission denied)')
            break
    return p


@contextlib.contextmanager
def atomic_output(path, mode: str = 'w', newline: str | None = None):
    """
    Open a temporary file beside `path`.

    On success it replaces `path`, on any error (or Ctrl-C) it is removed, so no partial output is
    left that looks like a finished one.
    """
    p = check_output_path(path)
    made = [d for d in reversed(p.parents) if not d.exists()]      # removed again on failure
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f'.{p.name}.', suffix='.partial', dir=p.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())           # the mode a plain open() would give
        with os.fdopen(fd, mode, newline=newline) as fh:
            yield fh
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        for d in reversed(made):
            with contextlib.suppress(OSError):
                d.rmdir()
        raise


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_text(path, text: str) -> None:
    with atomic_output(path) as fh:
        fh.write(text)
