"""
Make the files generated from the node schemas, and tell which are stale.

The config files config/<node>.yaml (every value the schema's default) and the reference
docs/parameters.md (every node's parameters table). `prb params --write` rewrites the stale
ones; `prb params --check` fails while one is stale (the test suite checks the same).
"""
from __future__ import annotations

from pathlib import Path

from prb_estimator.core.parameters import NODES, schema
from prb_estimator.core.parameters.files import SOURCE_CONFIG, markdown_table, params_yaml

DOCS = SOURCE_CONFIG.parent / 'docs' / 'parameters.md'

DOCS_INTRO = """\
# Node parameters

Generated from the schemas in `prb_estimator/core/parameters/<node>.py` by `prb params --write`:
edit the schema, not this file. Each node's shipped params file `config/<node>.yaml` carries
exactly these defaults, keyed `/**/<node>:` so that it applies in any namespace; a list whose
default is empty appears there as a commented example (a params file cannot type an empty
list), so the default applies. Ranges are inclusive and apply to every element of a list;
`×N` is a list's fixed length. A read-only parameter changes only with a restart; the others
also at run time (`ros2 param set`), checked the same way.
"""


def _markdown(text: str) -> str:
    """Return a schema's header as Markdown: its indented lines (commands) as code blocks."""
    out, code = [], []
    for line in text.splitlines() + ['']:
        if line.startswith(' '):
            code.append(line.strip() if not code else line[2:])
            continue
        if code:
            out += ['', '```', *code, '```', '']
            code = []
        out.append(line)
    return '\n'.join(out).strip()


def docs_text() -> str:
    """Return docs/parameters.md: the introduction, then one section per node."""
    parts = [DOCS_INTRO]
    for node in NODES:
        s = schema(node)
        header = _markdown(s.header)
        where = f'Shipped file: `config/{s.config}`.' if s.config else 'No shipped file.'
        parts.append(f'## {node}\n\n{header}\n\n{where}\n\n{markdown_table(s)}\n')
    return '\n'.join(parts)


def generated() -> dict[Path, str]:
    """Return {file: its text} for every config file and docs/parameters.md."""
    out = {}
    for node in NODES:
        s = schema(node)
        if s.config:
            out[SOURCE_CONFIG / s.config] = params_yaml(s)
    out[DOCS] = docs_text()
    return out


def stale() -> list[str]:
    """Return the generated files that are missing or differ from what the schemas make."""
    return [str(p) for p, t in generated().items() if not p.exists() or p.read_text() != t]


def write() -> list[str]:
    """Rewrite the stale files; return their paths."""
    written = []
    for p, t in generated().items():
        if not p.exists() or p.read_text() != t:
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(t)
            written.append(str(p))
    return written
