"""What the launch-file tests share: reading a stand-in launch description's transitions."""


def lifecycle_transitions(ld, key) -> dict:
    """
    Return {node key: transition ids in the order they take effect} of a launch description.

    `ld` is what a launch file made with the stand-in `launch` of the tests: an emitted event
    is ('emit', (target, id)) and takes effect now; an event handler is ('handler', (target,
    goal state, entities)) whose entities take effect once the target reaches its goal, which
    for the drivers' bring-up is 'inactive' (configure first, then activate). `key` turns a
    target's keyword arguments into the node's key.
    """
    out = {}
    for a in ld:
        if isinstance(a, tuple) and a[0] == 'emit':
            target, tid = a[1]
            out.setdefault(key(target), []).append(tid)
    for a in ld:
        if isinstance(a, tuple) and a[0] == 'handler':
            target, goal, entities = a[1]
            assert goal == 'inactive'
            out.setdefault(key(target), []).extend(e[1][1] for e in entities)
    return out
