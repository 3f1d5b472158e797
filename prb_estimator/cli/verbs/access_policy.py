"""`prb access-policy`: the SROS2 access policy of a lab graph (lab/access_policy.py)."""
from __future__ import annotations

import sys

HELP = ('write the SROS2 access policy of a lab graph (one enclave per node; only the listed '
        'enclaves may drive the coils)')


def add_arguments(p) -> None:
    """Add the verb's options to the parser p."""
    from prb_estimator.lab.access_policy import GRAPHS
    p.add_argument('--graph', choices=sorted(GRAPHS), default='sim_lab')
    p.add_argument('--out', default='-', help="policy XML file ('-': stdout)")


def main(args) -> int:
    """Write the policy, then list on stderr who may drive the coils."""
    from prb_estimator.core.input_files import write_text
    from prb_estimator.lab.access_policy import graph_policy
    text, who = graph_policy(args.graph)
    if args.out == '-':
        sys.stdout.write(text)
    else:
        write_text(args.out, text)
    for cmd, enclaves in who.items():
        print(f'{cmd}: {", ".join(enclaves)}', file=sys.stderr)
    return 0
