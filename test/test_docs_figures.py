"""
The measured figures in docs/ are generated from the JSON the benches wrote.

Every generated block in docs/benchmarks.md and docs/validation.md equals what
bench/docs_figures.py makes of bench/results/*.json, and every figure it shows has its JSON, with
the load average of the run.
"""
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'bench'))

import docs_figures  # noqa: E402


def test_docs_figures_are_the_bench_json():
    for doc, blocks in docs_figures.BLOCKS.items():
        text = (docs_figures.DOCS / doc).read_text()
        for name in blocks:
            assert docs_figures.BEGIN.format(name=name) in text, (doc, name)
            assert docs_figures.END.format(name=name) in text, (doc, name)
        assert docs_figures.doc_with_figures(doc, text) == text, \
            f'docs/{doc} and bench/results/*.json disagree: run ' \
            '.venv/bin/python bench/docs_figures.py --write'


def test_each_generated_bench_has_json_with_its_machine_state():
    for name in docs_figures.FORMATS:
        doc = json.loads((docs_figures.RESULTS / f'{name}.json').read_text())
        assert doc['meta']['bench'] == name
        assert len(doc['meta']['loadavg_start']) == 3 and len(doc['meta']['loadavg_end']) == 3
        # the bench script that wrote it (a mode of a bench writes a JSON of its own name)
        script = re.search(r'bench/(\w+\.py)', doc['meta']['command']).group(1)
        assert name.startswith(script[:-3]) and (ROOT / 'bench' / script).exists(), name
        # formats without error, shows something
        assert docs_figures.FORMATS[name](doc['results'])


def test_every_json_a_doc_cites_names_its_bench_script_and_load():
    cited = set()
    for doc in docs_figures.BLOCKS:
        cited |= set(re.findall(r'`([\w-]+)\.json`', (docs_figures.DOCS / doc).read_text()))
    assert {'lab_demo_seeds', 'bench_control', 'bench_control_registration'} <= cited
    for name in cited:
        meta = json.loads((docs_figures.RESULTS / f'{name}.json').read_text())['meta']
        script = re.search(r'bench/(\w+\.py)', meta['command']).group(1)
        assert (ROOT / 'bench' / script).exists(), (name, script)
        assert len(meta['loadavg_start']) == 3 and len(meta['loadavg_end']) == 3


def test_a_changed_figure_makes_the_docs_disagree(tmp_path):
    for f in docs_figures.RESULTS.glob('*.json'):
        (tmp_path / f.name).write_text(f.read_text())
    doc = json.loads((tmp_path / 'bench_prb.json').read_text())
    doc['results']['three_segments']['cold']['ours']['median_ms'] *= 2
    (tmp_path / 'bench_prb.json').write_text(json.dumps(doc))
    text = (docs_figures.DOCS / 'benchmarks.md').read_text()
    assert docs_figures.doc_with_figures('benchmarks.md', text, tmp_path) != text


def test_docs_figures_carry_no_dates_or_commits():
    for doc, blocks in docs_figures.BLOCKS.items():
        for name, make in blocks.items():
            text = make(docs_figures.RESULTS)
            assert not re.search(r'20\d\d-\d\d-\d\d', text), (doc, name)
            assert 'reference' in text, (doc, name)
