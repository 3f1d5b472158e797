"""
Count, per topic, the messages a process publishes, and write the counts when the node exits.

With the environment variable PRB_PUBLISH_COUNTS_DIR set, :func:`install_from_env` wraps rclpy's
``Publisher.publish`` (lifecycle publishers included: theirs calls it once it publishes) so that
every call that hands a message to the middleware is counted under the publisher's topic; at
exit :func:`write` puts ``{topic: count}`` into ``<dir>/<node fully qualified name>.json``
('/' → '_'). The demo and the recording tests compare these counts, made at the publishers, with
what a bag holds. Without the variable nothing is wrapped.
"""
from __future__ import annotations

import json
import os
import threading
from collections import Counter
from pathlib import Path

ENV = 'PRB_PUBLISH_COUNTS_DIR'

_counts: Counter = Counter()
_lock = threading.Lock()
_installed = False


def install_from_env() -> bool:
    """Wrap Publisher.publish to count when PRB_PUBLISH_COUNTS_DIR is set; return whether."""
    global _installed
    if _installed or not os.environ.get(ENV):
        return _installed
    from rclpy.publisher import Publisher
    publish = Publisher.publish

    def counted(self, msg):
        publish(self, msg)
        with _lock:
            _counts[self.topic_name] += 1
    Publisher.publish = counted
    _installed = True
    return True


def counts() -> dict[str, int]:
    """Return the messages published so far, per topic (empty unless installed)."""
    with _lock:
        return dict(_counts)


def path_for(folder, node_fqn: str) -> Path:
    """Return the counts file of node `node_fqn` ('/fixture_1/k3d40_node') in `folder`."""
    return Path(folder) / (node_fqn.strip('/').replace('/', '_') + '.json')


def write(node_fqn: str) -> Path | None:
    """Write the counts for `node_fqn` into PRB_PUBLISH_COUNTS_DIR; return the file or None."""
    folder = os.environ.get(ENV)
    if not _installed or not folder:
        return None
    path = path_for(folder, node_fqn)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix('.tmp')
    tmp.write_text(json.dumps(counts(), indent=1, sort_keys=True))
    tmp.replace(path)
    return path


def read_all(folder) -> dict[str, dict[str, int]]:
    """Return {file stem: {topic: count}} of every counts file in `folder`."""
    out = {}
    for p in sorted(Path(folder).glob('*.json')):
        try:
            out[p.stem] = {str(k): int(v) for k, v in json.loads(p.read_text()).items()}
        except (OSError, ValueError, AttributeError):
            continue
    return out
