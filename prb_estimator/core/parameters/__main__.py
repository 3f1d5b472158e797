"""Regenerate (--write) or check (--check, exit 1 when stale) config/<node>.yaml and the README
parameter tables from the node schemas."""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from prb_estimator.core.parameters import NODES, schema
from prb_estimator.core.parameters.files import SOURCE_CONFIG, markdown_table, params_yaml

README = SOURCE_CONFIG.parent / 'README.md'
BEGIN, END = '<!-- parameters:{node} (generated) -->', '<!-- /parameters:{node} -->'


def generated() -> dict[Path, str]:
    """{config file: its text} for every node with a shipped config."""
    out = {}
    for node in NODES:
        s = schema(node)
        if s.config:
            out[SOURCE_CONFIG / s.config] = params_yaml(s, s.shipped)
    return out


def readme_text(text: str) -> str:
    """README with every generated parameter table replaced by the schema's."""
    for node in NODES:
        b, e = BEGIN.format(node=node), END.format(node=node)
        block = f'{b}\n{markdown_table(schema(node))}\n{e}'
        pat = re.compile(re.escape(b) + '.*?' + re.escape(e), re.S)
        if pat.search(text):
            text = pat.sub(lambda _: block, text)
    return text


def stale() -> list[str]:
    bad = [str(p) for p, t in generated().items() if not p.exists() or p.read_text() != t]
    if README.exists():
        text = README.read_text()
        if readme_text(text) != text or any(BEGIN.format(node=n) not in text for n in NODES):
            bad.append(str(README))
    return bad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m prb_estimator.core.parameters', description=__doc__)
    ap.add_argument('--write', action='store_true', help='rewrite the stale files')
    ap.add_argument('--check', action='store_true', help='exit 1 when a file is stale')
    a = ap.parse_args(argv)
    if a.write:
        for p, t in generated().items():
            if not p.exists() or p.read_text() != t:
                p.write_text(t)
                print(f'wrote {p}')
        if README.exists():
            new = readme_text(README.read_text())
            if new != README.read_text():
                README.write_text(new)
                print(f'wrote {README}')
        return 0
    bad = stale()
    for p in bad:
        print(f'stale: {p} (run python -m prb_estimator.core.parameters --write)', file=sys.stderr)
    return 1 if bad and a.check else 0


if __name__ == '__main__':
    raise SystemExit(main())
