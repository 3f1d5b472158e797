"""
The SROS2 access policy of the lab graphs.

Generated from the graph description, shipped up to date, and only the operator console (and in the
closed loop the tip controller) may publish the coil commands or call `enable`.
"""
import xml.dom.minidom
from pathlib import Path

import pytest

from prb_estimator.lab import access_policy as ap

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize('graph', sorted(ap.GRAPHS))
def test_shipped_policy_is_the_generated_one(graph):
    nodes, n = ap.GRAPHS[graph]()
    text = ap.policy_xml(ap.profiles(nodes, n), f'SROS2 access policy of the {graph} graph')
    assert (ROOT / 'security' / f'{graph}.policy.xml').read_text() == text, \
        f'security/{graph}.policy.xml is stale: run prb access-policy --graph {graph} --out ...'
    doc = xml.dom.minidom.parseString(text)
    enclaves = [e.getAttribute('path') for e in doc.getElementsByTagName('enclave')]
    # a node each, the operator console and the recorder
    assert len(enclaves) == len(nodes) + 2 and len(set(enclaves)) == len(enclaves)


def test_who_may_drive_the_coils():
    nodes, n = ap.GRAPHS['sim_lab']()
    who = ap.drivers(ap.profiles(nodes, n))
    op = f'/prb/{ap.OPERATOR}'
    assert who == {'field_command': [op], 'force_command': [op], 'heartbeat': [op], 'enable': [op],
                   'coil_field_node/change_state': [op]}
    nodes, n = ap.GRAPHS['closed_loop']()
    who = ap.drivers(ap.profiles(nodes, n))
    assert who['field_command'] == ['/prb/tip_controller_node', op] and who['enable'] == [op]


def test_remaps_and_namespaces_are_applied():
    nodes, n = ap.GRAPHS['sim_lab']()
    prof = {p.enclave: p for p in ap.profiles(nodes, n)}
    coil = prof['/prb/coil_field_node']
    assert (
        'tracker/tip_pose' in coil.allow['subscribe'] and 'tip_pose' not in coil.allow['subscribe']
    )
    k = prof['/prb/fixture_1/k3d40_node']
    assert (
        k.namespace == '/fixture_1'
        and 'tare' in k.allow['reply']
        and 'wrench' in k.allow['publish']
    )
    est = prof['/prb/estimator_node']
    assert {'prb/contact_1/wrench', 'prb/contact_2/wrench'} <= set(est.allow['publish'])
    assert not any(
        c in p.allow['publish']
        for p in prof.values()
        if p.node != ap.OPERATOR
        for c in ap.COMMANDS
    )
