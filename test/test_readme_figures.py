"""README's measured figures are generated from the JSON the benches wrote: the block
in README.md equals what bench/readme_figures.py makes of bench/results/*.json, and every figure
it shows has its JSON, with the load average of the run."""
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'bench'))

import readme_figures  # noqa: E402


def test_readme_figures_are_the_bench_json():
    text = (ROOT / 'README.md').read_text()
    assert readme_figures.BEGIN in text and readme_figures.END in text
    assert readme_figures.readme_with_figures(text) == text, \
        'README.md and bench/results/*.json disagree: run .venv/bin/python bench/readme_figures.py --write'


def test_each_generated_bench_has_json_with_its_machine_state():
    for name in readme_figures.FORMATS:
        doc = json.loads((readme_figures.RESULTS / f'{name}.json').read_text())
        assert doc['meta']['bench'] == name
        assert len(doc['meta']['loadavg_start']) == 3 and len(doc['meta']['loadavg_end']) == 3
        assert (ROOT / 'bench' / f'{name}.py').exists()
        assert readme_figures.FORMATS[name](doc['results'])       # formats without error, shows something


def test_a_changed_figure_makes_the_readme_disagree(tmp_path):
    for f in readme_figures.RESULTS.glob('*.json'):
        (tmp_path / f.name).write_text(f.read_text())
    doc = json.loads((tmp_path / 'bench_prb.json').read_text())
    doc['results']['three_segments']['cold']['ours']['median_ms'] *= 2
    (tmp_path / 'bench_prb.json').write_text(json.dumps(doc))
    text = (ROOT / 'README.md').read_text()
    assert readme_figures.readme_with_figures(text, tmp_path) != text
