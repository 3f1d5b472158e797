"""
The parameter schemas and the one loader (no ROS).

Rcl's section-matching rules, type and range checks, cross-parameter checks, the generated files
being current, and every door (`prb solve --params`, `prb bag replay`, the camera loader) reading a
file the same way.
"""
import pytest

from prb_estimator.core.model.params import NAMED, TABLE1, prb_from_values
from prb_estimator.core.parameters.estimator_node import load_params_file
from prb_estimator.core.parameters import NODES, SCHEMAS, ParameterError, key_matches, load
from prb_estimator.core.parameters.generated import DOCS, generated, stale
from prb_estimator.core.parameters.files import (config_path, params_yaml, read_params_file,
                                                 ros_args)


@pytest.mark.parametrize(
    'key, fqn, ok',
    [
        ('/**', '/a/b/n', True),
        ('/**/n', '/n', True),
        ('/**/n', '/x/y/n', True),
        ('/**/n', '/x/m', False),
        ('n', '/n', True),
        ('n', '/fixture_1/n', False),
        ('/fixture_1/n', '/fixture_1/n', True),
        ('/*/n', '/a/n', True),
        ('/*/n', '/a/b/n', False),
        ('/*/n', '/n', False),
    ],
)
def test_section_keys_match_like_rcl(key, fqn, ok):
    assert key_matches(key, fqn) is ok


def test_generated_config_files_and_parameters_docs_are_current():
    assert stale() == [], 'run: prb params --write'


def test_prb_params_checks_the_generated_files(tmp_path, monkeypatch, capsys):
    from prb_estimator.cli.main import main
    from prb_estimator.core.parameters import generated as gen
    assert main(['params', '--check']) == 0
    stale_docs = tmp_path / 'parameters.md'
    stale_docs.write_text('old\n')
    monkeypatch.setattr(gen, 'DOCS', stale_docs)
    assert main(['params', '--check']) == 1
    assert 'stale: ' + str(stale_docs) in capsys.readouterr().err
    assert main(['params', '--write']) == 0 and stale_docs.read_text() == gen.docs_text()
    assert main(['params', '--check']) == 0


def test_generated_files_include_the_parameters_reference():
    files = generated()
    assert DOCS in files and DOCS.is_file()
    text = files[DOCS]
    for node in NODES:
        assert f'## {node}' in text
        for p in SCHEMAS[node]:
            assert f'| `{p.name}` |' in text, (node, p.name)


@pytest.mark.parametrize('node', [n for n in NODES if SCHEMAS[n].config])
def test_shipped_config_files_carry_the_defaults_and_no_empty_list(node):
    s = SCHEMAS[node]
    path = config_path(s.config)
    assert load(s, [path]).values == s.defaults()
    flat = dict(read_params_file(path)[0][1])
    assert not [k for k, v in flat.items() if v == []], 'ROS 2 cannot type an empty list'
    for p in s:
        if p.default == []:                      # absent (a commented example): the default
            assert p.name not in flat


@pytest.mark.parametrize('node', NODES)
def test_shipped_file_applies_in_any_namespace(node, tmp_path):
    s = SCHEMAS[node]
    f = tmp_path / 'p.yaml'
    f.write_text(params_yaml(s))
    for ns in ('/', '/fixture_1', '/lab/a'):
        got = load(s, [f], namespace=ns)
        # every value from the file, but an empty list (commented out: the default)
        assert all(src.startswith(str(f)) or (src == 'default' and s[n].default == [])
                   for n, src in got.sources.items())
        assert got.values == s.defaults()


def test_a_bare_node_key_applies_at_the_root_only(tmp_path):
    f = tmp_path / 'k.yaml'
    f.write_text('k3d40_node:\n  ros__parameters:\n    tare_seconds: 7.0\n')
    s = SCHEMAS['k3d40_node']
    assert load(s, [f]).values['tare_seconds'] == 7.0
    with pytest.raises(ParameterError, match='no section for /fixture_1/k3d40_node'):
        load(s, [f], namespace='/fixture_1')


def test_later_sections_files_and_overrides_win(tmp_path):
    a, b = tmp_path / 'a.yaml', tmp_path / 'b.yaml'
    a.write_text('/**/k3d40_node:\n  ros__parameters: {tare_seconds: 1.0, frame_id: a}\n'
                 '/**:\n  ros__parameters: {tare_seconds: 2.5}\n')
    b.write_text('/fixture_1/k3d40_node:\n  ros__parameters: {frame_id: b}\n')
    got = load(SCHEMAS['k3d40_node'], [a, b], ['publish_rate:=5'], namespace='/fixture_1')
    assert (got.values['tare_seconds'], got.values['frame_id'], got.values['publish_rate']) == (
        2.5,
        'b',
        5.0,
    )
    assert (
        got.sources['frame_id'].endswith('[/fixture_1/k3d40_node]')
        and got.sources['publish_rate'] == 'override'
    )


def test_types_sizes_ranges_choices_and_unknown_names_are_refused():
    s = SCHEMAS['k3d40_node']
    # int for a double
    assert load(s, overrides={'filter_cutoff_hz': 3}).values['filter_cutoff_hz'] == 3.0
    for bad, why in [
        ({'baudrate': 1.5}, 'type integer'),
        ({'calibration_matrix': [1.0] * 8}, 'needs 9'),
        ({'channels': [0, 1, 2]}, 'outside'),
        ({'data_type': 'int8'}, 'not one of'),
        ({'tare_second': 3}, 'unknown'),
        ({'tx_channels': 1}, 'tx_channels'),
        ({'calibration_matrix': [float('nan')] * 9}, 'not finite'),
    ]:
        with pytest.raises(ParameterError, match=why):
            load(s, overrides=bad)


def test_prb_set_and_lists_together_are_refused():
    s = SCHEMAS['estimator_node']
    lists = {'prb.gamma': [0.25] * 4, 'prb.k_eta': [2.0] * 3, 'prb.k_theta': [2.0] * 3}
    with pytest.raises(ParameterError, match="set prb_set to ''"):
        load(s, overrides={'prb_set': 'table1', **lists})
    assert prb_from_values(load(s, overrides={'prb_set': '', **lists}).values).gamma == (0.25,) * 4
    with pytest.raises(ParameterError, match='k_eta'):
        load(s, overrides={'prb_set': '', **lists, 'prb.k_eta': [2.0] * 2})


@pytest.mark.parametrize('prb_set', sorted(NAMED))
def test_prb_solve_reads_the_estimator_file_as_the_node_does(prb_set, tmp_path):
    s = SCHEMAS['estimator_node']
    f = tmp_path / 'estimator.yaml'
    f.write_text(params_yaml(s, {'prb_set': prb_set}))
    params, rod = load_params_file(f, namespace='/lab')
    assert params == NAMED[prb_set] == prb_from_values(load(s, [f], namespace='/lab').values)
    assert rod.length == s['length'].default


def test_flat_and_fit_forms_still_load(tmp_path):
    f = tmp_path / 'flat.yaml'
    f.write_text('prb: table1\n')
    assert load_params_file(f) == (TABLE1, None)
    f.write_text('/**:\n  ros__parameters:\n    length: 0.05\n')
    with pytest.raises(ValueError, match='needs prb_set'):
        load_params_file(f)


def test_ros_args_are_read_for_provenance():
    files, over, ns, name = ros_args(
        [
            'x',
            '--ros-args',
            '-r',
            '__ns:=/f1',
            '--params-file',
            'a.yaml',
            '-p',
            'tare_seconds:=5',
            '-r',
            '__node:=k',
        ]
    )
    assert (files, over, ns, name) == (['a.yaml'], {'tare_seconds': 5}, '/f1', 'k')
