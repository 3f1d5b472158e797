"""`prb params --write|--check`: the config files and parameter docs made from the node schemas."""
from __future__ import annotations

import sys

HELP = ('regenerate (--write) or check (--check) config/<node>.yaml and docs/parameters.md from '
        'the node parameter schemas')


def add_arguments(p) -> None:
    """Add the verb's options."""
    p.add_argument('--write', action='store_true', help='rewrite the stale files')
    p.add_argument('--check', action='store_true', help='exit 1 when a file is stale')


def main(args) -> int:
    """Write or list the stale generated files."""
    from prb_estimator.core.parameters import generated

    if args.write:
        for path in generated.write():
            print(f'wrote {path}')
        return 0
    bad = generated.stale()
    for path in bad:
        print(f'stale: {path} (run prb params --write)', file=sys.stderr)
    return 1 if bad and args.check else 0
