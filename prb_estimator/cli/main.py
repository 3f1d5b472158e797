"""`prb VERB ...`: the package's command line tool."""
from __future__ import annotations

import argparse
import importlib
import sys

# Verbs in the order `prb --help` lists them, each in the module cli/verbs/<verb with '_' for '-'>;
# a verb module that is not there is not offered.
VERBS = ['solve', 'estimate', 'reference', 'fit', 'calibrate', 'demo', 'control', 'bag', 'report',
         'params', 'access-policy', 'gsv8-emulator']


def build_parser() -> argparse.ArgumentParser:
    """Return the `prb` parser with a sub-parser per verb module found."""
    parser = argparse.ArgumentParser(prog='prb',
                                     description='PRB shape and contact-force estimation tools')
    sub = parser.add_subparsers(dest='verb', metavar='VERB')
    for name in VERBS:
        module = f'prb_estimator.cli.verbs.{name.replace("-", "_")}'
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name == module:
                continue
            raise
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP,
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_main=mod.main)
    return parser


def main(argv=None) -> int:
    """Run the verb argv names; a bad input or a failed run is one line on stderr."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, 'verb', None):
        parser.print_help()
        return 2
    try:
        return int(args._main(args) or 0)
    except (ValueError, KeyError) as exc:
        print(f'prb {args.verb}: error: {one_line(exc)}', file=sys.stderr)
        return 2
    except RuntimeError as exc:
        # a run that cannot go on: a node that did not come up, a service that never answered
        print(f'prb {args.verb}: error: {one_line(exc)}', file=sys.stderr)
        return 1
    except OSError as exc:           # a path that cannot be read or written
        where = f'{exc.filename}: ' if exc.filename else ''
        print(f'prb {args.verb}: error: {where}{exc.strerror or exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:        # Ctrl-C where the verb does not handle it itself
        print(f'prb {args.verb}: interrupted', file=sys.stderr)
        return 130


def one_line(exc: BaseException) -> str:
    """Return the exception's message on one line (its type's name if it has none)."""
    return ' '.join(str(exc).split()) or type(exc).__name__


if __name__ == '__main__':
    sys.exit(main())
