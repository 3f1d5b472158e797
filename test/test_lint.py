"""
Check the ROS 2 code style: ament_flake8 and ament_pep257 report nothing.

Both run through their Python APIs on every Python folder of the package (ament_flake8's
configuration: pycodestyle and pyflakes, lines up to 99 columns; ament_pep257: the ROS 2
docstring layout). A failure lists the findings.
"""
from pathlib import Path

from ament_flake8.main import main_with_errors as flake8_main
from ament_pep257.main import main as pep257_main

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = [str(ROOT / d) for d in ('prb_estimator', 'msg_adapters', 'test', 'bench', 'launch')]


def test_flake8(capsys):
    rc, errors = flake8_main(argv=FOLDERS)
    assert rc == 0 and not errors, '\n'.join(errors) or capsys.readouterr().out


def test_pep257(capsys):
    rc = pep257_main(argv=FOLDERS)
    out = capsys.readouterr()
    findings = [line for line in (out.out + out.err).splitlines() if ': D' in line]
    assert rc == 0, '\n'.join(findings) or out.out + out.err
