"""
Node parameters without ROS: one declarative schema per node (one module each), the one loader.

The loader reads params files; the config files and docs are generated from the schemas:

    from prb_estimator.core.parameters import SCHEMAS, load
    values = load(SCHEMAS['estimator_node'], ['config/estimator.yaml'], namespace='/lab').values

`prb params --write` regenerates config/<node>.yaml and docs/parameters.md from the schemas
(prb_estimator.core.parameters.generated); `prb params --check` fails when one is stale (the
test suite checks the same).
"""
from __future__ import annotations

from prb_estimator.core.parameters.files import (Loaded, config_path, key_matches, load,
                                                 parse_overrides, read_params_file)
from prb_estimator.core.parameters.schema import NodeSchema, Param, ParameterError

NODES = ('estimator_node', 'k3d40_node', 'coil_field_node', 'stereo_tracker_node',
         'sim_rig_node', 'tip_controller_node')


def schema(node: str) -> NodeSchema:
    """Return the schema of `node` (one of NODES)."""
    import importlib
    if node not in NODES:
        raise KeyError(f'no parameter schema for {node!r} (known: {", ".join(NODES)})')
    return importlib.import_module(f'prb_estimator.core.parameters.{node}').SCHEMA


class _Schemas(dict):
    def __missing__(self, node):
        self[node] = schema(node)
        return self[node]


SCHEMAS = _Schemas()

__all__ = ['NODES', 'SCHEMAS', 'Loaded', 'NodeSchema', 'Param', 'ParameterError', 'config_path',
           'key_matches', 'load', 'parse_overrides', 'read_params_file', 'schema']
