"""
Load node parameters from ROS 2 params files and overrides, by the rules rcl applies.

The one loader (a node's values, with where each came from), and the text of the generated
config files and parameter tables.

Section keys of a params file are node names with wildcards, as rcl matches them: ``/**`` is any
number of namespace tokens, ``/*`` one token, a key without a leading slash is at the root
(``k3d40_node`` is ``/k3d40_node`` only). Sections that match are applied in file order, files
in the order given, then the overrides (``name:=value``, values in YAML) — later wins.
"""
from __future__ import annotations

import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from prb_estimator.core.input_files import InputFileError, read_yaml
from prb_estimator.core.parameters.schema import NodeSchema, ParameterError

SOURCE_CONFIG = Path(__file__).resolve().parents[3] / 'config'
# rclpy's own parameters (and qos_overrides.*)
IGNORED = {'use_sim_time', 'start_type_description_service'}


def config_path(name: str) -> Path:
    """Return config/<name> of the source tree, else of the installed share/prb_estimator."""
    for base in (SOURCE_CONFIG, Path(sys.prefix) / 'share' / 'prb_estimator' / 'config'):
        if (base / name).is_file():
            return base / name
    try:
        from ament_index_python.packages import get_package_share_directory
        p = Path(get_package_share_directory('prb_estimator')) / 'config' / name
        if p.is_file():
            return p
    except Exception:  # noqa: BLE001 - no ament index
        pass
    return SOURCE_CONFIG / name


def node_fqn(node: str, namespace: str = '/') -> str:
    ns = '/' + namespace.strip('/') if namespace and namespace.strip('/') else ''
    return f'{ns}/{node}'


def key_matches(key: str, fqn: str) -> bool:
    """Tell whether params-file section `key` applies to the node `fqn` (rcl's wildcard rules)."""
    key = str(key)
    if not key.startswith('/'):
        key = '/' + key
    pattern = ''
    for tok in key.strip('/').split('/'):
        pattern += '(/[^/]+)*' if tok == '**' else '/[^/]+' if tok == '*' else '/' + re.escape(tok)
    return re.fullmatch(pattern, fqn) is not None


def _flatten(d: dict, prefix: str = '') -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f'{prefix}{k}.'))
        else:
            out[f'{prefix}{k}'] = v
    return out


def read_params_file(path) -> list[tuple[str, dict]]:
    """[(section key, {dotted name: value})] of a ROS 2 params file, in file order."""
    try:
        doc = read_yaml(path)
    except InputFileError as exc:
        raise ParameterError(f'params file {exc}') from None
    if not isinstance(doc, dict) or not doc:
        raise ParameterError(f'{path} is not a ROS 2 params file (<node>: ros__parameters: ...)')
    out = []
    for key, body in doc.items():
        if not isinstance(body, dict) or not isinstance(
            body.get('ros__parameters'), (dict, type(None))
        ):
            raise ParameterError(f'{path}: section {key} needs ros__parameters')
        out.append((str(key), _flatten(body.get('ros__parameters') or {})))
    return out


def parse_overrides(items) -> dict:
    """['name:=value', ...] (values in YAML, as `-p name:=value`) or a dict → {name: value}."""
    if isinstance(items, dict):
        return dict(items)
    out = {}
    for o in items or []:
        if ':=' not in o:
            raise ParameterError(f'override {o!r} must be name:=value')
        k, v = o.split(':=', 1)
        out[k.strip()] = yaml.safe_load(v) if v.strip() else ''
    return out


@dataclass
class Loaded:
    """A node's values and where each came from: 'default', '<file> [<section>]' or 'override'."""

    values: dict
    sources: dict = field(default_factory=dict)
    # (name, source) not in the schema (strict=False)
    unknown: list = field(default_factory=list)

    def from_files(self) -> dict:
        return {k: s for k, s in self.sources.items() if s not in ('default', 'override')}

    def non_default(self) -> dict:
        return {k: s for k, s in self.sources.items() if s != 'default'}


def load(
    schema: NodeSchema,
    files=(),
    overrides=None,
    namespace: str = '/',
    node: str | None = None,
    strict: bool = True,
) -> Loaded:
    """
    Load a node's values: the defaults, the files' sections for the node, the overrides.

    `schema`'s defaults, then every section of `files` that applies to the node `namespace`/`node`
    (default: the schema's node name), then `overrides`. Each value is checked by the schema
    (integers accepted for doubles), then the cross-parameter checks run. Unknown names in a
    section naming this node, or in the overrides, are errors (in a wildcard section ``/**`` they
    belong to other nodes and are skipped). strict=False skips the checks and unknown names (used
    for start-up provenance next to the node's own declarations).
    """
    fqn = node_fqn(node or schema.node, namespace)
    values, sources = schema.defaults(), {n: 'default' for n in schema.names}
    given: list[tuple[str, object, str, bool]] = []
    unknown: list = []
    for path in [f for f in (files or []) if f]:
        sections = read_params_file(path)
        matched = [(key, flat) for key, flat in sections if key_matches(key, fqn)]
        if strict and not matched:
            raise ParameterError(
                f'{path} has no section for {fqn} (keys: {", ".join(k for k, _ in sections)}); '
                f'use /**/{node or schema.node}: to apply it in any namespace'
            )
        for key, flat in matched:
            named = key.strip('/').split('/')[-1] == (node or schema.node)
            given += [(k, v, f'{path} [{key}]', named) for k, v in flat.items()]
    given += [(k, v, 'override', True) for k, v in parse_overrides(overrides).items()]
    for name, value, src, named in given:
        if name in IGNORED or name.startswith('qos_overrides.'):
            continue
        if name not in schema:
            if named and strict:
                raise ParameterError(f'unknown {schema.node} parameter {name!r} ({src}); known: '
                                     f'{", ".join(schema.names)}')
            if strict and not any(name in s for s in _all_schemas()):
                raise ParameterError(
                    f'parameter {name!r} ({src}) is declared by no node (a typo?); '
                    f'{schema.node} knows: {", ".join(schema.names)}'
                )
            if named:
                unknown.append((name, src))
            continue
        if value is None or (value == [] and not schema[name].is_array):
            continue
        values[name] = schema[name].check(value) if strict else value
        sources[name] = src
    if strict:
        schema.cross_check(values)
    return Loaded(values, sources, unknown)


def _all_schemas() -> list:
    from prb_estimator.core.parameters import NODES, SCHEMAS
    return [SCHEMAS[n] for n in NODES]


def ros_args(argv) -> tuple[list, dict, str, str | None]:
    """
    Return (params files, -p overrides, namespace, node-name remap) of a command line.

    Read from its --ros-args sections (what rcl reads), for start-up provenance.
    """
    files, over, ns, name = [], {}, '/', None
    argv = list(argv or [])
    inside = False
    i = 0
    while i < len(argv):
        a = argv[i]
        if a == '--ros-args':
            inside = True
        elif a == '--':
            inside = False
        elif inside and a == '--params-file' and i + 1 < len(argv):
            files.append(argv[i + 1])
            i += 1
        elif inside and a in ('-p', '--param') and i + 1 < len(argv):
            over.update(parse_overrides([argv[i + 1]]))
            i += 1
        elif inside and a in ('-r', '--remap') and i + 1 < len(argv):
            src, _, dst = argv[i + 1].partition(':=')
            if src == '__ns':
                ns = dst
            elif src == '__node':
                name = dst
            i += 1
        i += 1
    return files, over, ns, name


# -- generated files ------------------------------------------------------------------------------
def _yaml_scalar(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        r = repr(v)
        return r if ('.' in r or 'e' in r or 'inf' in r or 'nan' in r) else r + '.0'
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return (
            yaml.safe_dump(v, default_style=None).strip().removesuffix('...').strip()
            if v
            else "''"
        )
    if isinstance(v, (list, tuple)):
        return '[' + ', '.join(_yaml_scalar(x) for x in v) + ']'
    raise TypeError(v)


def _with_point(text: str) -> str:
    # 1e-09 → 1.0e-09: YAML 1.1 (rcl) reads a float only with a decimal point
    return re.sub(r'(?<![\d.])(\d+)e([+-]?\d+)', r'\1.0e\2', text)


def params_yaml(schema: NodeSchema, values: dict | None = None) -> str:
    """
    Return the params file of `schema`: all its parameters, `values` over the defaults.

    Keyed ``/**/<node>`` so that it applies in any namespace; each line says unit and meaning.
    An empty list at its empty default (which a params file cannot type) is written as the
    parameter's example, commented out: the key is absent, so the node keeps the default.
    """
    vals = schema.defaults()
    vals.update(values or {})
    lines = [f'# {line}'.rstrip() for line in schema.header.splitlines()]
    lines += [f'# GENERATED from prb_estimator/core/parameters/{schema.node}.py by '
              '`prb params --write`: edit the schema, not this file.',
              '# SI units. Applies in any namespace (`/**/' + schema.node + '`). A commented',
              '# `# name: value   # example` line is not loaded: the default applies.',
              f'/**/{schema.node}:', '  ros__parameters:']
    open_group = None
    for p in schema.params:
        group, _, leaf = p.name.rpartition('.')
        indent = '    '
        if group:
            if group != open_group:
                lines.append(f'    {group}:')
                open_group = group
            indent = '      '
        else:
            open_group = None
        note = (f'{p.unit}; ' if p.unit else '') + p.description
        if p.read_only:
            note += ' [read-only]'
        if vals[p.name] == [] and p.default == []:
            lines.append(f'{indent}# {leaf}: {_with_point(_yaml_scalar(p.example))}   # example, '
                         f'not loaded (default []); {note}')
        else:
            lines.append(f'{indent}{leaf}: {_with_point(_yaml_scalar(vals[p.name]))}   # {note}')
    return '\n'.join(lines) + '\n'


def markdown_table(schema: NodeSchema) -> str:
    """Return the parameters table: name, type, default, unit, range / choices, meaning."""
    rows = [
        '| parameter | type | default | unit | range / choices | meaning |',
        '|---|---|---|---|---|---|',
    ]
    for p in schema.params:
        lim = (
            (f'[{p.range[0]:g}, {p.range[1]:g}]' if p.range else '')
            + (', '.join(repr(c) for c in p.choices) if p.choices else '')
            + (f' ×{p.size}' if p.size else '')
        )
        desc = p.description.replace('|', '\\|') + (' (read-only)' if p.read_only else '')
        rows.append(
            f'| `{p.name}` | {p.type} | `{_yaml_scalar(p.default)}` | {p.unit} | {lim} | {desc} |'
        )
    return '\n'.join(rows)
