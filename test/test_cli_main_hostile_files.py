"""
Special files and hostile inputs given to `prb`: one line, exit 2, nothing replaced.

Outputs that are a device, a FIFO, a socket or a directory are refused and left as they are;
inputs that are not regular files are refused before they are read; duplicate keys, extra CSV
values, over-long lines, deep nesting and scenarios asking for unbounded work are refused with
their stated limit. Cases that would hang if the check were missing run in their own process.
"""
import json
import os
from pathlib import Path
import socket
import stat
import subprocess
import sys
import tempfile

import numpy as np
import pytest

from prb_estimator.cli import api
from prb_estimator.cli.main import main as prb
from prb_estimator.core import input_files

ROOT = Path(__file__).resolve().parent.parent
TABLE1_YAML = ROOT / 'config/prb_table1.yaml'
EXAMPLE = ROOT / 'config/example_scenario.json'
SCENARIO = json.loads(EXAMPLE.read_text())
LOADS = 'fx,fy,fz,mx,my,mz\n0,0,0.001,0,0,0\n0.001,0,0,0,0,0\n'
DATA_HEADER = 'fx,fy,fz,mx,my,mz,x,y,z\n'


def scenario(**changes) -> str:
    s = json.loads(json.dumps(SCENARIO))
    s.update(changes)
    return json.dumps(s)


def contacts(n: int) -> list:
    arcs = np.linspace(0.0, SCENARIO['length'], n + 2)[1:-1]
    return [{'arc_length': float(a), 'position': [float(a), 0.0, 0.0]} for a in arcs]


def tracked(n: int) -> dict:
    return {'points': [[float(x), 0.0, 0.0] for x in np.linspace(0, SCENARIO['length'], n)],
            'sigma': 1e-4}


DUPLICATE_KEY = scenario()[:-1] + ', "length": 0.05}'
DUPLICATE_NESTED = scenario().replace('"arc_length": 0.03,',
                                      '"arc_length": 0.03, "arc_length": 0.02,')
DEEP_JSON = '[' * 100000 + ']' * 100000
LONG_FIELD = LOADS + '0,' + '1' * 5_000_000 + ',0,0,0,0\n'
QUOTED_FIELD = LOADS + '0,"' + ('1' * 60000 + '\n') * 3 + '",0,0,0,0\n'

# (case id, verb and arguments, input text or bytes written to {in}, what the message names).
# {in}: the input file of the case, {out}: a new output path, {fifo}: a FIFO, {null}: /dev/null,
# {socket}: a listening UNIX socket, {link}: a symbolic link to {null}, {dir}: a directory.
IN_PROCESS = [
    # outputs that are not a regular file or a new path
    ('solve out fifo', 'solve --params {table1} --loads {loads} --out {fifo}', None,
     'is a FIFO (named pipe), not a regular file'),
    ('solve out dev null', 'solve --params {table1} --loads {loads} --out {null}', None,
     'is a character device, not a regular file'),
    ('solve out link to dev null', 'solve --params {table1} --loads {loads} --out {link}', None,
     'is a character device'),
    ('solve out socket', 'solve --params {table1} --loads {loads} --out {socket}', None,
     'is a socket, not a regular file'),
    ('estimate out fifo', 'estimate --scenario {example} --out {fifo}', None, 'is a FIFO'),
    ('estimate out dev null', 'estimate --scenario {example} --out {null}', None,
     'is a character device'),
    ('fit out dev null', 'fit --data {data} --params {table1} --out {null} --quiet', None,
     'is a character device'),
    ('fit report dev null', 'fit --data {data} --params {table1} --out {out} --report {null} '
     '--quiet', None, 'is a character device, not a directory'),
    ('reference out fifo', 'reference --random 3 --steps 4 --out {fifo} --quiet', None,
     'is a FIFO'),
    ('reference shapes dev null', 'reference --random 3 --steps 4 --out {out} --shapes {null} '
     '--quiet', None, 'is a character device'),
    ('calibrate out fifo', 'calibrate {dir}/nobag --out {fifo}', None, 'is a FIFO'),
    ('calibrate report dev null', 'calibrate {dir}/nobag --out {out} --report {null}', None,
     'is a character device'),
    ('access-policy out fifo', 'access-policy --out {fifo}', None, 'is a FIFO'),
    ('report out dev null', 'report {dir} --out {null}', None,
     'is a character device, not a directory'),
    ('report out a file', 'report {dir} --out {loads}', None, 'is a file, not a directory'),
    # inputs that are not regular files (a FIFO or a device: in their own process, below)
    ('estimate scenario directory', 'estimate --scenario {dir} --out {out}', None,
     'is a directory'),
    ('solve loads socket', 'solve --params {table1} --loads {socket} --out {out}', None,
     'is a socket, not a regular file'),
    # malformed text
    ('estimate duplicate key', 'estimate --scenario {in} --out {out}', DUPLICATE_KEY,
     'duplicate key "length" in one JSON object'),
    ('estimate duplicate nested key', 'estimate --scenario {in} --out {out}', DUPLICATE_NESTED,
     'duplicate key "arc_length"'),
    ('solve params duplicate key', 'solve --params {in} --loads {loads} --out {out}',
     TABLE1_YAML.read_text().replace('length:', 'length: 0.05\n    length:', 1),
     'duplicate key'),
    ('estimate json nested too deep', 'estimate --scenario {in} --out {out}', DEEP_JSON,
     ':1: JSON nested deeper than 32 levels'),
    ('solve params yaml nested too deep', 'solve --params {in} --loads {loads} --out {out}',
     'a: ' + '[' * 100000 + ']' * 100000 + '\n', 'YAML nested too deep'),
    ('estimate utf-16', 'estimate --scenario {in} --out {out}', scenario().encode('utf-16'),
     'UTF-16 byte order mark'),
    ('estimate byte order mark inside', 'estimate --scenario {in} --out {out}',
     '\n\ufeff' + scenario(), ':2: a byte order mark (U+FEFF) inside the text'),
    ('solve loads extra column', 'solve --params {table1} --loads {in} --out {out}',
     LOADS + '0,0,0.001,0,0,0,7\n', ':4: 7 values, but the header has 6 columns'),
    ('solve loads extra empty column', 'solve --params {table1} --loads {in} --out {out}',
     LOADS.replace('0.001,0,0,0,0,0', '0.001,0,0,0,0,0,'), ':3: 7 values'),
    ('fit data extra column', 'fit --data {in} --params {table1} --out {out} --quiet',
     DATA_HEADER + '0,0,0,0,0,0,0.05,0,0,1\n', ':2: 10 values, but the header has 9 columns'),
    ('solve loads 5 MB field', 'solve --params {table1} --loads {in} --out {out}', LONG_FIELD,
     ':4: line longer than 65536 characters'),
    ('solve loads long quoted field', 'solve --params {table1} --loads {in} --out {out}',
     QUOTED_FIELD, ':4: not a CSV row (field larger than field limit'),
    ('solve loads long header', 'solve --params {table1} --loads {in} --out {out}',
     'fx,' * 30000 + '\n', ':1: line longer than 65536 characters'),
    ('solve loads byte order mark in a value', 'solve --params {table1} --loads {in} --out {out}',
     LOADS + '0,\ufeff0,0,0,0,0\n', "column 'fy': '\\ufeff0' (it has a byte order mark, U+FEFF)"),
    # the work a scenario asks for
    ('estimate 17 contacts', 'estimate --scenario {in} --out {out}',
     scenario(contacts=contacts(17)), '17 contacts; at most 16 fixtures'),
    ('estimate 1000 contacts', 'estimate --scenario {in} --out {out}',
     scenario(contacts=contacts(1000)), '1000 contacts; at most 16'),
    ('estimate too many tracked points', 'estimate --scenario {in} --out {out}',
     scenario(tracked_shape=tracked(5000)), 'tracked_shape: 5000 points; at most 4096'),
    ('estimate too many shape points', 'estimate --scenario {in} --out {out}',
     scenario(shape_points=10 ** 9), '"shape_points" must be at most 2000'),
    ('fit data too many rows', 'fit --data {in} --params {table1} --out {out} --quiet',
     DATA_HEADER + '0,0,0,0,0,0,0.05,0,0\n' * 1_000_001, 'more than 1000000 data rows'),
    ('estimate file too large', 'estimate --scenario {big} --out {out}', None,
     'more than the 16 MiB'),
]

# Inputs that would block or never end if they were read: each in its own process.
SUBPROCESS = [
    ('solve loads dev zero', 'solve --params {table1} --loads /dev/zero --out {out}',
     '/dev/zero: is a character device, not a regular file'),
    ('solve loads fifo', 'solve --params {table1} --loads {fifo} --out {out}',
     'is a FIFO (named pipe), not a regular file'),
    ('solve params fifo', 'solve --params {fifo} --loads {loads} --out {out}', 'is a FIFO'),
    ('estimate scenario dev zero', 'estimate --scenario /dev/zero --out {out}',
     'is a character device'),
    ('estimate scenario fifo', 'estimate --scenario {fifo} --out {out}', 'is a FIFO'),
    ('fit data dev zero', 'fit --data /dev/zero --params {table1} --out {out} --quiet',
     'is a character device'),
    ('fit data fifo', 'fit --data {fifo} --params {table1} --out {out} --quiet', 'is a FIFO'),
    # refused before the closed loop starts (it would run a while, not hang)
    ('control out fifo', 'control --out {fifo} --no-plot', 'is a FIFO (named pipe), not a '
     'directory'),
]


@pytest.fixture
def special(tmp_path):
    """Make a FIFO, a null device, a listening socket and a link to it; yield the fields."""
    (tmp_path / 'loads.csv').write_text(LOADS)
    rows = [[0, 0, 1e-3, 0, 0, 0], [1e-3, 0, 0, 0, 0, 0], [0, 1e-3, 0, 0, 1e-4, 0]]
    (tmp_path / 'data.csv').write_text(DATA_HEADER + ''.join(
        ','.join(map(repr, [float(v) for v in r] + [0.05, 0.0, 0.0])) + '\n' for r in rows))
    os.mkfifo(tmp_path / 'fifo')
    with open(tmp_path / 'big.json', 'wb') as fh:              # sparse: nothing is written
        fh.truncate(17 * 2 ** 20)
    null = '/dev/null'
    try:                  # as root, a private null device: a regression replaces only that one
        os.mknod(tmp_path / 'null', stat.S_IFCHR | 0o666, os.makedev(1, 3))
        null = str(tmp_path / 'null')
    except OSError:
        pass              # not root: /dev is not writable, so /dev/null cannot be replaced
    os.symlink(null, tmp_path / 'link')
    short = tempfile.mkdtemp(prefix='prbsock')                 # socket paths are short
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.bind(os.path.join(short, 's'))
    sock.listen(1)
    fields = {'table1': TABLE1_YAML, 'example': EXAMPLE, 'loads': tmp_path / 'loads.csv',
              'data': tmp_path / 'data.csv', 'fifo': tmp_path / 'fifo', 'null': null,
              'link': tmp_path / 'link', 'socket': os.path.join(short, 's'), 'dir': tmp_path,
              'big': tmp_path / 'big.json', 'out': tmp_path / 'out' / 'result.csv'}
    try:
        yield fields
    finally:
        sock.close()
        os.unlink(fields['socket'])
        os.rmdir(short)


def kinds(fields) -> dict:
    """Return the file type of each special file (they must be the same after a case)."""
    return {k: stat.S_IFMT(os.stat(fields[k]).st_mode)
            for k in ('fifo', 'null', 'link', 'socket', 'loads', 'data')}


def check_refusal(code, err, verb, expect):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, err
    assert len(lines) == 1, err
    assert lines[0].startswith(f'prb {verb}: error: ') and 'Traceback' not in err, err
    assert expect in lines[0], lines[0]


def listing(d: Path) -> list:
    return sorted(str(p.relative_to(d)) for p in d.rglob('*'))


@pytest.mark.parametrize('case', IN_PROCESS, ids=[c[0] for c in IN_PROCESS])
def test_hostile_file_is_one_line_exit_2_and_nothing_replaced(case, special, tmp_path, capsys):
    name, argline, text, expect = case
    inp = tmp_path / ('in.json' if '--scenario {in}' in argline else
                      'in.yaml' if '--params {in}' in argline else 'in.csv')
    if text is not None:
        inp.write_bytes(text if isinstance(text, bytes) else text.encode())
    before, types = listing(tmp_path), kinds(special)
    args = argline.format(**special, **{'in': inp}).split()
    code = prb(args)
    check_refusal(code, capsys.readouterr().err, args[0], expect)
    assert kinds(special) == types, 'a special file was replaced'
    assert stat.S_ISCHR(os.stat('/dev/null').st_mode)
    assert listing(tmp_path) == before, 'no output, no partial file'


@pytest.mark.graph                    # each case runs `prb` in its own process (it could hang)
@pytest.mark.parametrize('case', SUBPROCESS, ids=[c[0] for c in SUBPROCESS])
def test_special_input_is_refused_before_it_is_read(case, special, tmp_path):
    name, argline, expect = case
    before, types = listing(tmp_path), kinds(special)
    args = argline.format(**special).split()
    r = subprocess.run([sys.executable, '-m', 'prb_estimator.cli.main', *args],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    check_refusal(r.returncode, r.stderr, args[0], expect)
    assert kinds(special) == types
    assert listing(tmp_path) == before


def test_byte_order_mark_at_the_start_is_skipped(tmp_path, capsys):
    """A CSV and a scenario saved with a UTF-8 BOM read as without it."""
    (tmp_path / 'plain.csv').write_text(LOADS)
    (tmp_path / 'bom.csv').write_bytes(b'\xef\xbb\xbf' + LOADS.encode())
    for name in ('plain', 'bom'):
        assert prb(['solve', '--params', str(TABLE1_YAML), '--loads',
                    str(tmp_path / f'{name}.csv'), '--out', str(tmp_path / f'{name}_tips.csv'),
                    '--quiet']) == 0
    assert (tmp_path / 'bom_tips.csv').read_text() == (tmp_path / 'plain_tips.csv').read_text()
    (tmp_path / 's.json').write_bytes(b'\xef\xbb\xbf' + EXAMPLE.read_bytes())
    assert input_files.read_json(tmp_path / 's.json') == SCENARIO
    capsys.readouterr()


def test_limits_themselves_are_accepted():
    """The most contacts, tracked points and shape points a scenario may ask for pass."""
    s = json.loads(scenario(contacts=contacts(api.MAX_CONTACTS),
                            tracked_shape=tracked(api.MAX_TRACKED_POINTS),
                            shape_points=api.MAX_SHAPE_POINTS))
    out = api.validate_scenario(s)
    assert len(out['contacts']) == api.MAX_CONTACTS
    assert len(out['tracked_shape']['points']) == api.MAX_TRACKED_POINTS


def test_row_count(tmp_path):
    """Data lines after the header are counted, with or without a last newline."""
    for text, n in ((DATA_HEADER, 0), (DATA_HEADER + '1\n2\n', 2), (DATA_HEADER + '1\n2', 2),
                    ('', 0)):
        (tmp_path / 'd.csv').write_text(text)
        assert input_files.check_row_count(tmp_path / 'd.csv', 2) == n
    (tmp_path / 'd.csv').write_text(DATA_HEADER + '1\n2\n3')
    with pytest.raises(input_files.InputFileError, match='more than 2 rows'):
        input_files.check_row_count(tmp_path / 'd.csv', 2)


def test_nesting_and_line_limits_themselves_are_accepted(tmp_path):
    """JSON nested exactly MAX_JSON_DEPTH deep and a CSV line of MAX_CSV_LINE characters read."""
    depth = input_files.MAX_JSON_DEPTH
    (tmp_path / 'deep.json').write_text('[' * depth + ']' * depth)
    assert input_files.read_json(tmp_path / 'deep.json') is not None
    (tmp_path / 'brackets.json').write_text(json.dumps({'k': '[' * 100}))
    assert input_files.read_json(tmp_path / 'brackets.json') == {'k': '[' * 100}
    value = '0.' + '0' * (input_files.MAX_CSV_LINE - len('0,0,0,0,0,') - 2)
    (tmp_path / 'wide.csv').write_text('fx,fy,fz,mx,my,mz\n0,0,0,0,0,' + value + '\n')
    chunks = list(input_files.iter_csv_columns(tmp_path / 'wide.csv', api.LOAD_COLUMNS))
    assert chunks[0][1].shape == (1, 6)
