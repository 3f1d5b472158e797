"""
The validation layer for input files and output paths (no rclpy, no argparse).

Every problem with a file a user gives is one :class:`InputFileError` whose message names the
file, the line or the key, and what is wrong, in one line; the `prb` verbs print it and exit 2.
Mappings are checked against their known keys (an unknown key is refused with the known ones,
so a typo such as ``tip_forcee`` never goes unnoticed), values against their type and shape.
Only regular files are read (:func:`open_input`), within stated limits (MAX_TEXT_BYTES,
MAX_CSV_LINE, MAX_JSON_DEPTH), and a key given twice is refused. Outputs are written through
:func:`atomic_output`, to a new path or over a regular file only (never over a device, a FIFO
or a socket): a failed or interrupted run leaves no partial file that looks valid.
"""
from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import re
import stat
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


# -- limits ---------------------------------------------------------------------------------------
# A params file or a scenario is a few kilobytes; a scenario with the most contacts and tracked
# points its validation allows is well under a megabyte.
MAX_TEXT_BYTES = 16 * 2**20
# A row of numbers is a few hundred characters (a float is at most 24); the header may name more
# columns than are read, so the cap leaves room for wide tables but not for a file without lines.
MAX_CSV_LINE = 65536
# A scenario nests at most four levels (tracked_shape, points, a point); a params file five.
MAX_JSON_DEPTH = 32


def _file_kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return 'a directory'
    if stat.S_ISFIFO(mode):
        return 'a FIFO (named pipe)'
    if stat.S_ISCHR(mode):
        return 'a character device'
    if stat.S_ISBLK(mode):
        return 'a block device'
    if stat.S_ISSOCK(mode):
        return 'a socket'
    return 'not a regular file'


def _not_regular(path, mode: int) -> InputFileError:
    kind = _file_kind(mode)
    if kind == 'a directory':
        return InputFileError(f'{path}: is a directory, not a file')
    return InputFileError(f'{path}: is {kind}, not a regular file')


def open_input(path, newline: str | None = None):
    """
    Open `path` for reading as UTF-8 text; a byte order mark at its start is skipped.

    Only a regular file is opened: a directory, a device (``/dev/zero``), a FIFO or a socket is
    refused before anything is read from it (a FIFO is opened without waiting for a writer, so
    the check cannot hang).
    """
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputFileError(f'{path}: no such file') from None
    except NotADirectoryError:
        raise InputFileError(f'{path}: a part of the path is a file, not a directory') from None
    except OSError as exc:
        raise InputFileError(f'{path}: cannot read ({exc.strerror or exc})') from None
    if not stat.S_ISREG(st.st_mode):
        raise _not_regular(path, st.st_mode)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise InputFileError(f'{path}: cannot read ({exc.strerror or exc})') from None
    try:
        st = os.fstat(fd)                        # the file opened, not the one looked at
        if not stat.S_ISREG(st.st_mode):
            raise _not_regular(path, st.st_mode)
        os.set_blocking(fd, True)
        return open(fd, encoding='utf-8-sig', newline=newline)
    except BaseException:
        os.close(fd)
        raise


def _decode_error(path, exc: UnicodeDecodeError, data: bytes = b'') -> InputFileError:
    if data.startswith((b'\xff\xfe', b'\xfe\xff')):
        return InputFileError(f'{path}: not a text file in UTF-8: it starts with a UTF-16 byte '
                              'order mark (save it as UTF-8)')
    return InputFileError(f'{path}: not a text file ({exc.reason} at byte {exc.start})')


def _read_text(path) -> str:
    with open_input(path) as fh:
        size = os.fstat(fh.fileno()).st_size
        if size > MAX_TEXT_BYTES:
            raise InputFileError(f'{path}: {size / 2**20:.1f} MiB, more than the '
                                 f'{MAX_TEXT_BYTES // 2**20} MiB a params file or a scenario may '
                                 'have')
        data = fh.buffer.read(MAX_TEXT_BYTES + 1)
    try:
        text = data.decode('utf-8-sig')
    except UnicodeDecodeError as exc:
        raise _decode_error(path, exc, data) from None
    if '\ufeff' in text:
        line = text[:text.index('\ufeff')].count('\n') + 1
        raise InputFileError(f'{path}:{line}: a byte order mark (U+FEFF) inside the text; only '
                             'one at the very start of a file is allowed')
    return text


class _UniqueKeyLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses a key given twice in one mapping (YAML keeps the last)."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict = {}
            for key_node, _ in node.value:
                if key_node.tag == 'tag:yaml.org,2002:merge':
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.setdefault(key, key_node.start_mark.line)
                except TypeError:                    # an unhashable key: the base refuses it
                    continue
                if first != key_node.start_mark.line:
                    raise yaml.constructor.ConstructorError(
                        None, None, f'duplicate key {key!r} (first on line {first + 1}); the '
                        'last one would silently win', key_node.start_mark)
        return super().construct_mapping(node, deep)


def read_yaml(path) -> Any:
    """Return the YAML document of `path`; a syntax error names its line and column."""
    text = _read_text(path)
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f':{mark.line + 1}:{mark.column + 1}' if mark is not None else ''
        raise InputFileError(
            f'{path}{where}: YAML syntax error: {exc.problem or exc.context}'
        ) from None
    except yaml.YAMLError as exc:
        raise InputFileError(f'{path}: YAML syntax error: {exc}') from None
    except RecursionError:
        raise InputFileError(f'{path}: YAML nested too deep to read') from None


class _DuplicateKey(Exception):
    pass


def _unique_keys(pairs) -> dict:
    out = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKey(k)
        out[k] = v
    return out


_JSON_STRING = re.compile(r'"(?:[^"\\\n]|\\.)*"')


def _check_json_depth(path, text: str) -> None:
    """Refuse JSON nested deeper than MAX_JSON_DEPTH, before the (recursive) parser sees it."""
    brackets = np.frombuffer(_JSON_STRING.sub('""', text).encode('utf-8', 'replace'),
                             dtype=np.uint8)
    depth = np.cumsum(np.isin(brackets, (ord('['), ord('{'))), dtype=np.int64) \
        - np.cumsum(np.isin(brackets, (ord(']'), ord('}'))), dtype=np.int64)
    if depth.size and depth.max() > MAX_JSON_DEPTH:
        at = int(np.argmax(depth > MAX_JSON_DEPTH))
        line = brackets[:at].tobytes().count(b'\n') + 1
        raise InputFileError(f'{path}:{line}: JSON nested deeper than {MAX_JSON_DEPTH} levels')


def read_json(path) -> Any:
    """
    Return the JSON document of `path`; a syntax error names its line and column.

    A key given twice in one object is refused (JSON parsers keep the last one, silently), and so
    is nesting deeper than MAX_JSON_DEPTH.
    """
    text = _read_text(path)
    _check_json_depth(path, text)
    try:
        return json.loads(text, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as exc:
        raise InputFileError(
            f'{path}:{exc.lineno}:{exc.colno}: not valid JSON ({exc.msg})'
        ) from None
    except _DuplicateKey as exc:
        raise InputFileError(f'{path}: duplicate key "{exc.args[0]}" in one JSON object; the '
                             'last one would silently win') from None
    except RecursionError:
        raise InputFileError(f'{path}: JSON nested too deep to read') from None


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
    header columns ignored), `chunk_rows` rows at a time, so memory does not grow with the file.
    Every row has as many values as the header has columns, every line at most MAX_CSV_LINE
    characters, and every value read is a finite number; the first bad one raises InputFileError
    naming the file, the line and the column. A byte order mark at the start is skipped.
    `progress(bytes_read)` is called after each chunk.
    """
    with open_input(path, newline='') as fh:
        try:
            first = _read_line(path, fh, 1)
            header = next(csv.reader([first]), [])
        except UnicodeDecodeError as exc:
            raise InputFileError(f'{path}:1: not a CSV header ({exc})') from None
        except csv.Error as exc:
            raise InputFileError(f'{path}:1: not a CSV header ({exc})') from None
        header = [h.strip() for h in header]
        missing = [c for c in columns if c not in header]
        if missing:
            raise InputFileError(
                f'{path}: missing column(s) {", ".join(missing)} (need {",".join(columns)}; '
                f'the header has {_shown(",".join(header)) if header else "nothing"})'
            )
        cols = [header.index(c) for c in columns]
        line = 2
        while True:
            try:
                lines = []
                while len(lines) < chunk_rows:
                    text = _read_line(path, fh, line + len(lines))
                    if not text:
                        break
                    lines.append(text)
            except UnicodeDecodeError as exc:
                raise InputFileError(
                    f'{path}: not a text file after line {line} ({exc.reason})'
                ) from None
            if not lines:
                return
            data = _parse_rows(path, lines, line, cols, columns, len(header))
            if data.size:
                yield line, data
            line += len(lines)
            if progress is not None:
                progress(fh.buffer.tell() if hasattr(fh, 'buffer') else 0)


def check_row_count(path, max_rows: int, what: str = 'rows') -> int:
    """
    Return the number of data lines of the CSV `path` (after the header), at most `max_rows`.

    For a file that is read whole (not streamed): its lines are counted in blocks, without
    keeping them, and a file with more than `max_rows` is refused before it is parsed.
    """
    lines, last = 0, b'\n'
    with open_input(path) as fh:
        while lines - 1 <= max_rows:
            block = fh.buffer.read(2 ** 20)
            if not block:
                lines += last != b'\n'            # a last line without its newline
                break
            lines += block.count(b'\n')
            last = block[-1:]
    if lines - 1 > max_rows:
        raise InputFileError(f'{path}: more than {max_rows} {what}')
    return max(lines - 1, 0)


def _read_line(path, fh, number: int) -> str:
    """Return the next line of `fh` ('' at the end); one longer than MAX_CSV_LINE is refused."""
    text = fh.readline(MAX_CSV_LINE + 1)
    if len(text) > MAX_CSV_LINE and text[-1] not in '\r\n':
        raise InputFileError(f'{path}:{number}: line longer than {MAX_CSV_LINE} characters (a '
                             'row of numbers is a few hundred)')
    return text


def _shown(value: str, width: int = 40) -> str:
    """Return repr(value), shortened to about `width` characters, a byte order mark named."""
    bom = ' (it has a byte order mark, U+FEFF)' if '\ufeff' in value else ''
    if len(value) > width:
        return f'{value[:width]!r}… ({len(value)} characters){bom}'
    return f'{value!r}{bom}'


def _parse_rows(path, lines, first_line, cols, names, n_columns) -> np.ndarray:
    """
    Return the columns `cols` of CSV `lines` as floats.

    The fast C parser when every line has the header's number of fields, and on any problem a
    row-by-row pass that names the first bad line.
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
        full = all(t.count(',') == n_columns - 1 for t in lines if t.strip())
        if full and np.isfinite(data).all() and (
                data.shape[0] == len(lines)
                or data.shape[0] == sum(1 for t in lines if t.strip())):
            return data
    except (ValueError, UserWarning):
        pass
    rows = []
    reader = csv.reader(lines)
    k = 0
    while True:
        where = f'{path}:{first_line + k}'
        try:
            row = next(reader)
        except StopIteration:
            break
        except csv.Error as exc:
            raise InputFileError(f'{where}: not a CSV row ({exc})') from None
        k = reader.line_num
        if not row or (len(row) == 1 and not row[0].strip()):
            continue                                 # blank lines are no rows (as csv.DictReader)
        if len(row) <= max(cols):
            raise InputFileError(
                f'{where}: {len(row)} value(s), but the header has column '
                f'{names[int(np.argmax(cols))]!r} '
                f'at position {max(cols) + 1}'
            )
        if len(row) != n_columns:
            raise InputFileError(f'{where}: {len(row)} values, but the header has {n_columns} '
                                 'columns')
        vals = []
        for c, n in zip(cols, names):
            try:
                v = float(row[c])
            except ValueError:
                raise InputFileError(
                    f'{where}: not a number in column {n!r}: {_shown(row[c])}'
                ) from None
            if not np.isfinite(v):
                raise InputFileError(
                    f'{where}: not a finite number in column {n!r}: {_shown(row[c])}'
                )
            vals.append(v)
        rows.append(vals)
    return np.array(rows, dtype=float).reshape(-1, len(cols))


# -- outputs --------------------------------------------------------------------------------------
def check_output_path(path) -> Path:
    """
    Return `path` as a Path if it can be written as a file, else raise InputFileError.

    It is a new path or an existing regular file (a symbolic link is followed): a directory, a
    device (``/dev/null``), a FIFO or a socket is refused, since writing the output would replace
    it with a file; its first existing parent is a writable directory.
    """
    p = Path(path)
    if str(path) == '':
        raise InputFileError(f'{path!r}: --out names a directory; give a file name')
    try:
        st = os.stat(p)
    except FileNotFoundError:
        st = None
    except NotADirectoryError:
        st = None                                # a parent is a file: refused below
    except OSError as exc:
        raise InputFileError(f'{path}: cannot write ({exc.strerror or exc})') from None
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise InputFileError(f'{path}: --out names a directory; give a file name')
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise InputFileError(f'{path}: is {_file_kind(st.st_mode)}, not a regular file; an '
                             'output is written to a new or a regular file only')
    _check_first_parent(path, p)
    return p


def _check_first_parent(path, p: Path) -> None:
    """Raise InputFileError unless the first existing parent of `p` is a writable directory."""
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputFileError(f'{path}: {parent} is a file, not a directory')
            if not os.access(parent, os.W_OK):
                raise InputFileError(f'{path}: cannot write in {parent} (permission denied)')
            return


def check_output_dir(path) -> Path:
    """
    Return `path` as a Path if it can be an output folder, else raise InputFileError.

    It is a new path or an existing directory (a device, a FIFO, a socket or a file is refused);
    its first existing parent is a writable directory.
    """
    p = Path(path)
    try:
        st = os.stat(p)
    except (FileNotFoundError, NotADirectoryError):
        st = None
    except OSError as exc:
        raise InputFileError(f'{path}: cannot write ({exc.strerror or exc})') from None
    if st is not None:
        if not stat.S_ISDIR(st.st_mode):
            kind = 'a file' if stat.S_ISREG(st.st_mode) else _file_kind(st.st_mode)
            raise InputFileError(f'{path}: is {kind}, not a directory; an output folder is a new '
                                 'path or a directory')
        if not os.access(p, os.W_OK):
            raise InputFileError(f'{path}: cannot write in it (permission denied)')
        return p
    _check_first_parent(path, p)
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
        check_output_path(p)                    # still a new path or a regular file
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
