"""
Malformed inputs, several of each kind, table-driven.

Each `prb` verb exits 2 with one line on stderr naming the file, line or key and the problem, no
traceback, and no output file. Plus `prb fit`'s refusal of a failed fit and `prb solve`'s
streaming.
"""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from prb_estimator.cli.main import main as prb
from prb_estimator.core.model.solvers import solve_tip_loads
from prb_estimator.core.model.params import PAPER_FEA_ROD, TABLE1

ROOT = Path(__file__).resolve().parent.parent
TABLE1_YAML = ROOT / 'config/prb_table1.yaml'
SCENARIO = json.loads((ROOT / 'config/example_scenario.json').read_text())
GOOD_PARAMS = (
    'prb:\n  gamma1: 0.1699\n  k_eta2: 2.5064\n  k_eta3: 4.8339\n  k_theta2: 2.4914\n  k_theta3: '
    '5.0303\n'
    'length: 0.05\nyoungs_modulus: 350.0e+6\nsecond_moment: 4.91e-14\n'
)


def scenario(**changes):
    s = json.loads(json.dumps(SCENARIO))
    for k, v in changes.items():
        if v is ...:
            del s[k]
        else:
            s[k] = v
    return json.dumps(s)


def contact0(**changes):
    s = json.loads(json.dumps(SCENARIO))
    for k, v in changes.items():
        if v is ...:
            del s['contacts'][0][k]
        else:
            s['contacts'][0][k] = v
    return json.dumps(s)


LOADS = 'fx,fy,fz,mx,my,mz\n0,0,0.001,0,0,0\n0.001,0,0,0,0,0\n'
# (case id, verb + arguments with {in} = the input file and {out} = the output, input text, what
# the message must name)
CASES = [
    # prb solve: the params file
    (
        'solve params yaml syntax',
        'solve --params {in} --loads {loads} --out {out}',
        '/**:\n  ros__parameters:\n    prb: {gamma1: 0.17\n',
        ':4:1: YAML syntax error',
    ),
    (
        'solve params yaml tab',
        'solve --params {in} --loads {loads} --out {out}',
        'prb:\n\tgamma1: 0.17\n',
        ':2:1: YAML syntax error',
    ),
    (
        'solve params wrong type',
        'solve --params {in} --loads {loads} --out {out}',
        GOOD_PARAMS.replace('0.1699', 'abc'),
        "'prb.gamma1': 'abc' is not of type double",
    ),
    (
        'solve params list for number',
        'solve --params {in} --loads {loads} --out {out}',
        GOOD_PARAMS.replace('length: 0.05', 'length: [0.05]'),
        "'length': [0.05] is not of type double",
    ),
    (
        'solve params negative length',
        'solve --params {in} --loads {loads} --out {out}',
        GOOD_PARAMS.replace('length: 0.05', 'length: -0.05'),
        "'length': -0.05 is outside",
    ),
    (
        'solve params unknown key',
        'solve --params {in} --loads {loads} --out {out}',
        GOOD_PARAMS.replace('length:', 'lenght:'),
        "unknown key(s) 'lenght' (known: prb, length",
    ),
    (
        'solve params unknown prb key',
        'solve --params {in} --loads {loads} --out {out}',
        GOOD_PARAMS.replace('k_eta3', 'k_eta_3'),
        "unknown estimator_node parameter 'prb.k_eta_3'",
    ),
    (
        'solve params unknown ros key',
        'solve --params {in} --loads {loads} --out {out}',
        TABLE1_YAML.read_text().replace('length:', 'lenght:'),
        "parameter 'lenght'",
    ),
    (
        'solve params missing prb',
        'solve --params {in} --loads {loads} --out {out}',
        'length: 0.05\nyoungs_modulus: 350.0e+6\nsecond_moment: 4.91e-14\n',
        'needs prb_set',
    ),
    (
        'solve params yaml 1.1 exponent',
        'solve --params {in} --loads {loads} --out {out}',
        GOOD_PARAMS.replace('350.0e+6', '3.5e8'),
        'YAML reads 3.5e8 as text',
    ),
    (
        'solve params missing one',
        'solve --params {in} --loads {loads} --out {out}',
        GOOD_PARAMS.replace('  k_theta3: 5.0303\n', ''),
        'k_theta3',
    ),
    (
        'solve params rod incomplete',
        'solve --params {in} --loads {loads} --out {out}',
        GOOD_PARAMS.replace('second_moment: 4.91e-14\n', ''),
        'rod geometry incomplete: has length, youngs_modulus but not second_moment',
    ),
    (
        'solve params unknown prb_set',
        'solve --params {in} --loads {loads} --out {out}',
        TABLE1_YAML.read_text().replace("prb_set: ''", 'prb_set: table9'),
        "'table9'",
    ),
    (
        'solve params gamma too big',
        'solve --params {in} --loads {loads} --out {out}',
        GOOD_PARAMS.replace('0.1699', '0.7'),
        "'prb.gamma1': 0.7 is outside",
    ),
    (
        'solve params five and lists differ',
        'solve --params {in} --loads {loads} --out {out}',
        GOOD_PARAMS.replace(
            'prb:\n',
            'prb:\n  gamma: [0.25, 0.25, 0.25, 0.25]\n  k_eta: [1, 1, 1]\n  k_theta: [1, 1, 1]\n',
        ),
        'describe different models',
    ),
    ('solve params empty', 'solve --params {in} --loads {loads} --out {out}', '', 'empty file'),
    (
        'solve params not a mapping',
        'solve --params {in} --loads {loads} --out {out}',
        '- 1\n- 2\n',
        'not a YAML mapping',
    ),
    (
        'solve params is a directory',
        'solve --params {dir} --loads {loads} --out {out}',
        None,
        'is a directory',
    ),
    (
        'solve params missing file',
        'solve --params {dir}/nope.yaml --loads {loads} --out {out}',
        None,
        'no such file',
    ),
    (
        'solve params binary',
        'solve --params {in} --loads {loads} --out {out}',
        b'\xff\xfe\x00prb',
        'not a text file',
    ),
    # prb solve: the loads file and the output
    (
        'solve loads missing column',
        'solve --params {table1} --loads {in} --out {out}',
        'fx,fy,fz,mx,my\n0,0,0,0,0\n',
        'missing column(s) mz',
    ),
    (
        'solve loads not a number',
        'solve --params {table1} --loads {in} --out {out}',
        LOADS + '0,abc,0,0,0,0\n',
        ":4: not a number in column 'fy': 'abc'",
    ),
    (
        'solve loads nan',
        'solve --params {table1} --loads {in} --out {out}',
        LOADS + '0,0,nan,0,0,0\n',
        ":4: not a finite number in column 'fz'",
    ),
    (
        'solve loads inf',
        'solve --params {table1} --loads {in} --out {out}',
        LOADS.replace('0.001,0,0,0,0,0', '0.001,inf,0,0,0,0'),
        ":3: not a finite number in column 'fy'",
    ),
    (
        'solve loads short row',
        'solve --params {table1} --loads {in} --out {out}',
        LOADS + '0,0,0\n',
        ':4: 3 value(s)',
    ),
    (
        'solve loads empty field',
        'solve --params {table1} --loads {in} --out {out}',
        LOADS + '0,,0,0,0,0\n',
        ":4: not a number in column 'fy'",
    ),
    (
        'solve loads empty file',
        'solve --params {table1} --loads {in} --out {out}',
        '',
        'missing column(s)',
    ),
    (
        'solve loads is a directory',
        'solve --params {table1} --loads {dir} --out {out}',
        None,
        'is a directory',
    ),
    (
        'solve loads missing file',
        'solve --params {table1} --loads {dir}/nope.csv --out {out}',
        None,
        'no such file',
    ),
    (
        'solve out is a directory',
        'solve --params {table1} --loads {loads} --out {dir}',
        None,
        'names a directory',
    ),
    (
        'solve out under a file',
        'solve --params {table1} --loads {loads} --out {loads}/t.csv',
        None,
        'is a file, not a directory',
    ),
    (
        'solve bad prb option',
        'solve --params {table1} --loads {loads} --out {out} --prb 1,2',
        None,
        '--prb takes five',
    ),
    # prb estimate: the scenario
    (
        'estimate contacts null',
        'estimate --scenario {in} --out {out}',
        scenario(contacts=None),
        '"contacts" must be a list, got null',
    ),
    (
        'estimate contacts not a list',
        'estimate --scenario {in} --out {out}',
        scenario(contacts={'a': 1}),
        '"contacts" must be a list',
    ),
    (
        'estimate contact not a mapping',
        'estimate --scenario {in} --out {out}',
        scenario(contacts=[0.03]),
        'contacts[0]" must be a mapping',
    ),
    (
        'estimate contact without arc_length',
        'estimate --scenario {in} --out {out}',
        contact0(arc_length=...),
        'contacts[0]: give either "arc_length" or "arc_length_prior"',
    ),
    (
        'estimate contact without position',
        'estimate --scenario {in} --out {out}',
        contact0(position=...),
        'contacts[0]: no "position"',
    ),
    (
        'estimate position_sigma negative',
        'estimate --scenario {in} --out {out}',
        contact0(position_sigma=-1e-3),
        '"position_sigma" must be at least 0',
    ),
    (
        'estimate tracked_shape not a mapping',
        'estimate --scenario {in} --out {out}',
        scenario(tracked_shape=[[0, 0, 0]]),
        'tracked_shape: expected a mapping',
    ),
    (
        'estimate tracked_shape without sigma',
        'estimate --scenario {in} --out {out}',
        scenario(tracked_shape={'points': [[0, 0, 0], [0.01, 0, 0]]}),
        "tracked_shape: missing key(s) 'sigma'",
    ),
    (
        'estimate tracked_shape bad point',
        'estimate --scenario {in} --out {out}',
        scenario(tracked_shape={'points': [[0, 0, 0], [0.01, 0]], 'sigma': 1e-4}),
        '"points[1]" must have 3 numbers',
    ),
    (
        'estimate dipole_direction with tip load',
        'estimate --scenario {in} --out {out}',
        json.dumps(
            {
                **{
                    k: v
                    for k, v in SCENARIO.items()
                    if k
                    not in ('field', 'field_gradient', 'dipole_moment', 'magnet_mass', 'gravity')
                },
                'tip_force': [0, 0, 1e-3],
                'dipole_direction': [1, 0, 0],
            }
        ),
        'not both',
    ),
    (
        'estimate contact unknown key',
        'estimate --scenario {in} --out {out}',
        contact0(arc=0.03),
        "contacts[0]: unknown key(s) 'arc' (known: arc_length, arc_length_prior, position, "
        "position_sigma)",
    ),
    (
        'estimate contact position short',
        'estimate --scenario {in} --out {out}',
        contact0(position=[0.03, 0]),
        '"position" must have 3 numbers',
    ),
    (
        'estimate contacts out of order',
        'estimate --scenario {in} --out {out}',
        contact0(arc_length=0.07),
        'arc lengths (or prior means) increasing',
    ),
    (
        'estimate contact beyond tip',
        'estimate --scenario {in} --out {out}',
        scenario(contacts=[{'arc_length': 0.09, 'position': [0.08, 0, 0]}]),
        'arc lengths (or prior means) increasing',
    ),
    (
        'estimate unknown key',
        'estimate --scenario {in} --out {out}',
        scenario(tip_forcee=[0, 0, 1e-3]),
        "unknown key(s) 'tip_forcee' (known: length",
    ),
    (
        'estimate tip load and field',
        'estimate --scenario {in} --out {out}',
        scenario(tip_force=[0, 0, 1e-3]),
        'not both',
    ),
    (
        'estimate field part without field',
        'estimate --scenario {in} --out {out}',
        scenario(field=...),
        'given without "field"',
    ),
    (
        'estimate wrong type',
        'estimate --scenario {in} --out {out}',
        scenario(length='abc'),
        '"length" must be a number',
    ),
    (
        'estimate boolean number',
        'estimate --scenario {in} --out {out}',
        scenario(magnet_mass=True),
        '"magnet_mass" must be a number',
    ),
    (
        'estimate field short',
        'estimate --scenario {in} --out {out}',
        scenario(field=[0.0, 0.01]),
        '"field" must have 3 numbers',
    ),
    (
        'estimate field nan text',
        'estimate --scenario {in} --out {out}',
        scenario(field=[0.0, 'NaN', 0.0]),
        '"field[1]" must be a number',
    ),
    (
        'estimate gradient length',
        'estimate --scenario {in} --out {out}',
        scenario(field_gradient=[0.0] * 8),
        '"field_gradient" must have 9 numbers',
    ),
    (
        'estimate missing prb',
        'estimate --scenario {in} --out {out}',
        scenario(prb=...),
        "missing key(s) 'prb'",
    ),
    (
        'estimate prb unknown key',
        'estimate --scenario {in} --out {out}',
        scenario(prb={**SCENARIO['prb'], 'k_theta4': 1.0}),
        "prb: unknown key(s) 'k_theta4'",
    ),
    (
        'estimate prb bad string',
        'estimate --scenario {in} --out {out}',
        scenario(prb='table9'),
        "'table9' is neither a named set",
    ),
    (
        'estimate shape points',
        'estimate --scenario {in} --out {out}',
        scenario(shape_points=3),
        '"shape_points" must be at least 25',
    ),
    (
        'estimate json syntax',
        'estimate --scenario {in} --out {out}',
        scenario()[:-2],
        'not valid JSON',
    ),
    (
        'estimate not an object',
        'estimate --scenario {in} --out {out}',
        '[1, 2]',
        'expected a mapping',
    ),
    (
        'estimate out is a directory',
        'estimate --scenario {example} --out {dir}',
        None,
        'names a directory',
    ),
    # prb fit
    (
        'fit params yaml syntax',
        'fit --data {data} --params {in} --out {out} --quiet',
        'prb: {gamma1: 0.17\n',
        'YAML syntax error',
    ),
    (
        'fit init unknown key',
        'fit --data {data} --params {table1} --init {in} --out {out} --quiet',
        GOOD_PARAMS.replace('k_eta3', 'k_eta33'),
        "unknown estimator_node parameter 'prb.k_eta33'",
    ),
    (
        'fit data missing column',
        'fit --data {in} --params {table1} --out {out} --quiet',
        'fx,fy,fz,mx,my,mz,x,y\n0,0,0,0,0,0,0.05,0\n',
        'missing column(s) z',
    ),
    (
        'fit data not a number',
        'fit --data {in} --params {table1} --out {out} --quiet',
        'fx,fy,fz,mx,my,mz,x,y,z\n0,0,0,0,0,0,0.05,0,zero\n',
        ":2: not a number in column 'z'",
    ),
    (
        'fit data no rows',
        'fit --data {in} --params {table1} --out {out} --quiet',
        'fx,fy,fz,mx,my,mz,x,y,z\n',
        'no data rows',
    ),
    (
        'fit data unreachable tip',
        'fit --data {in} --params {table1} --out {out} --quiet',
        'fx,fy,fz,mx,my,mz,x,y,z\n' + '0,0,0,0,0,0,0.05,0,0\n' * 5 + '0,0,0,0,0,0,0.06,0,0\n',
        'data row 6 (of 6)',
    ),
    (
        'fit out is a directory',
        'fit --data {data} --params {table1} --out {dir} --quiet',
        None,
        'names a directory',
    ),
    # prb reference
    (
        'reference out is a directory',
        'reference --random 3 --steps 4 --out {dir} --quiet',
        None,
        'names a directory',
    ),
    (
        'reference out under a file',
        'reference --random 3 --steps 4 --out {loads}/r.csv --quiet',
        None,
        'is a file, not a directory',
    ),
    (
        'reference zero cases',
        'reference --random 0 --out {out} --quiet',
        None,
        '--random takes a number',
    ),
    # prb demo: it replaces its output folder, so never one that is not a previous demo's
    (
        'demo out is a foreign folder',
        'demo --out {files} --steps 1',
        None,
        'not a previous demo output',
    ),
    ('demo out is a file', 'demo --out {loads} --steps 1', None, '--out names a file'),
    ('demo bad stall', 'demo --out {dir}/d --stall 3', None, '--stall takes STEP:SECONDS'),
    # prb calibrate: the outputs are checked before the calibration runs
    (
        'calibrate out is a directory',
        'calibrate {dir}/nobag --out {dir}',
        None,
        'names a directory',
    ),
    (
        'calibrate report under a file',
        'calibrate {dir}/nobag --out {out} --report {loads}/r.json',
        None,
        'is a file, not a directory',
    ),
    # prb bag replay (the parameters are read before the bag)
    (
        'replay params yaml syntax',
        'bag replay {dir}/nobag --out {out} --params {in}',
        'estimator_node:\n  ros__parameters:\n    length: [0.08\n',
        'YAML syntax error',
    ),
    (
        'replay unknown parameter',
        'bag replay {dir}/nobag --out {out} --param lenght:=0.08',
        None,
        "unknown estimator_node parameter 'lenght'",
    ),
    (
        'replay wrong type',
        'bag replay {dir}/nobag --out {out} --param length:=abc',
        None,
        "'length'",
    ),
]


@pytest.fixture(scope='module')
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp('inputs')
    (d / 'loads.csv').write_text(LOADS)
    loads = np.array([[0, 0, 1e-3, 0, 0, 0], [1e-3, 0, 0, 0, 0, 0], [0, 1e-3, 0, 0, 1e-4, 0],
                      [0, 0, -2e-3, 0, 0, 5e-5], [2e-3, 1e-3, 0, 0, 0, 0], [0, 0, 0, 0, 2e-4, 0]])
    tips = solve_tip_loads(TABLE1, PAPER_FEA_ROD, loads[:, :3], loads[:, 3:]).kin.tip
    (d / 'data.csv').write_text('fx,fy,fz,mx,my,mz,x,y,z\n' + ''.join(
        ','.join(repr(float(v)) for v in r) + '\n' for r in np.hstack([loads, tips])))
    return d


@pytest.mark.parametrize('case', CASES, ids=[c[0] for c in CASES])
def test_malformed_input_is_one_line_exit_2_and_no_output(case, files, tmp_path, capsys):
    name, argline, text, expect = case
    inp = tmp_path / ('in.yaml' if '--params {in}' in argline or '--init {in}' in argline else
                      'in.json' if '--scenario {in}' in argline else 'in.csv')
    if text is not None:
        inp.write_bytes(text if isinstance(text, bytes) else text.encode())
    out = tmp_path / 'out' / 'result.csv'
    args = argline.format(**{'in': inp, 'out': out, 'dir': tmp_path, 'loads': files / 'loads.csv',
                             'data': files / 'data.csv', 'table1': TABLE1_YAML, 'files': files,
                             'example': ROOT / 'config/example_scenario.json'}).split()
    before = sorted(p.name for p in tmp_path.rglob('*'))
    code = prb(args)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, err
    assert len(lines) == 1, err
    assert lines[0].startswith(f'prb {args[0]}: error: ') and 'Traceback' not in err
    assert expect in lines[0], lines[0]
    if '{in}' in argline:
        assert inp.name in lines[0], 'the message names the file'
    assert (
        not out.exists() and sorted(p.name for p in tmp_path.rglob('*')) == before
    ), 'no output file'
    assert sorted(p.name for p in files.iterdir()) == ['data.csv', 'loads.csv'], 'nothing deleted'


@pytest.mark.graph
def test_console_script_prints_no_traceback(tmp_path):
    """Run the installed entry point, in its own process: exit 2, one line, nothing written."""
    (tmp_path / 's.json').write_text(scenario(contacts=None))
    r = subprocess.run([sys.executable, '-m', 'prb_estimator.cli.main', 'estimate', '--scenario',
                        str(tmp_path / 's.json'), '--out', str(tmp_path / 'o.json')],
                       capture_output=True, text=True, timeout=60)
    assert (
        r.returncode == 2 and r.stderr.count('\n') == 1 and 'Traceback' not in r.stderr
    ), r.stderr
    assert not (tmp_path / 'o.json').exists()


def test_solve_streams_in_chunks_like_one_batch(tmp_path):
    """Chunked streaming gives the one-batch answer row for row, in order."""
    rng = np.random.default_rng(7)
    loads = np.hstack(
        [
            rng.uniform(-4e-3, 4e-3, (23, 3)),
            np.zeros((23, 1)),
            rng.uniform(-2.5e-4, 2.5e-4, (23, 2)),
        ]
    )
    (tmp_path / 'l.csv').write_text('fx,fy,fz,mx,my,mz\n' + ''.join(
        ','.join(map(repr, r)) + '\n' for r in loads.tolist()))
    assert prb(['solve', '--params', str(TABLE1_YAML), '--loads', str(tmp_path / 'l.csv'), '--out',
                str(tmp_path / 't.csv'), '--chunk-rows', '5']) == 0
    tips = np.loadtxt(tmp_path / 't.csv', delimiter=',', skiprows=1)
    ref = solve_tip_loads(TABLE1, PAPER_FEA_ROD, loads[:, :3], loads[:, 3:]).kin.tip
    np.testing.assert_allclose(tips, ref, atol=1e-12)


def test_failed_solve_chunk_leaves_no_output(tmp_path, capsys):
    """Check a bad line after several good chunks: exit 2 and no TIPS.csv, not a truncated one."""
    rows = ['0,0,0.001,0,0,0'] * 12 + ['0,0,x,0,0,0']
    (tmp_path / 'l.csv').write_text('fx,fy,fz,mx,my,mz\n' + '\n'.join(rows) + '\n')
    assert prb(['solve', '--params', str(TABLE1_YAML), '--loads', str(tmp_path / 'l.csv'), '--out',
                str(tmp_path / 't.csv'), '--chunk-rows', '4']) == 2
    assert ':14: not a number' in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ['l.csv']


def test_fit_refuses_a_failed_fit_unless_asked(files, tmp_path, capsys):
    """
    One row no PRB can solve among good ones.

    Nothing written and exit 1; with --write-anyway the file is written and its header says FIT
    FAILED.
    """
    data = (files / 'data.csv').read_text() + '100,100,100,0,1,1,0.01,0,0\n'
    (tmp_path / 'd.csv').write_text(data)
    out = tmp_path / 'fit.yaml'
    args = [
        'fit',
        '--data',
        str(tmp_path / 'd.csv'),
        '--params',
        str(TABLE1_YAML),
        '--out',
        str(out),
        '--quiet',
        '--max-evaluations',
        '20',
        '--coarse',
        '0',
    ]
    assert prb(args) == 1
    err = capsys.readouterr().err
    assert 'the fit failed' in err and 'not written' in err
    assert not out.exists()
    assert prb(args + ['--write-anyway']) == 1
    assert out.read_text().startswith('# FIT FAILED: ')
