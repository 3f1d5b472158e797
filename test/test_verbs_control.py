"""
Check that `prb control` refuses bad input before any node starts.

`prb control`: bad input is one clear line on stderr and exit 2, before any node
starts (the scenario itself runs in test_lab_closed_loop).
"""
import pytest

from prb_estimator.cli.main import main


@pytest.mark.parametrize('argv, words', [
    (['--period', '0'], '--period must be positive'),
    (['--radius', 'nan'], '--radius must be positive'),
    (['--center', '0', 'inf'], '--center must be two finite values'),
    (['--ki', '-1'], '--ki must be ≥ 0'),
    (['--ki', '3'], 'ki × max_dt must be < 2'),
    (['--radius', '0.05'], 'is not reachable'),            # a 100 mm circle: beyond b_max
    (['--fixtures', '--radius', '0.005', '--center', '0', '-0.005'], 'is not reachable'),
])
def test_bad_input_is_one_line_and_exit_2(argv, words, tmp_path, capsys):
    rc = main(['control', '--out', str(tmp_path / 'cl'), '--no-plot', *argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert (
        len(err.splitlines()) == 1 and err.startswith('prb control: error:') and words in err
    ), err
    assert not (tmp_path / 'cl' / 'logs').exists()          # nothing was started


def test_bad_choice_is_rejected_by_the_parser(capsys):
    with pytest.raises(SystemExit) as exc:
        main(['control', '--realism', 'perfect'])
    assert exc.value.code == 2
    assert "invalid choice: 'perfect'" in capsys.readouterr().err
