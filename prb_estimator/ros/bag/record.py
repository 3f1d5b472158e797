"""
Record topics of a live graph into a rosbag2 bag (mcap) without a ROS install.

The bag holds the message definitions; raw (CDR) subscriptions on a node the caller spins, written
by rosbags.

Like `ros2 bag record`, a topic is subscribed once a publisher of it is discovered, with a QoS
adapted to the publishers' offers (reliable only if all offer reliable, transient local only if
all offer it, so a latched `constraints` is caught however late the recorder starts), and the
publishers' offered QoS is stored so that `ros2 bag play` republishes with it. Log time = the
middleware's receive time of each message (the node clock under simulated time), so a busy
executor does not reorder the topics. The open chunk is flushed every `flush_period` s so that a
recording that is killed loses at most that much (BagReader salvages the rest).

By default the topics include every node's latched ``<node>/parameters`` snapshot, wherever in
the graph it is, and the bag's metadata (custom_data) names the package that recorded it
(:func:`package_provenance`): ``prb_estimator_version`` and ``prb_estimator_git_commit``.
"""
from __future__ import annotations

import functools
import re
import threading
import xml.etree.ElementTree as ET
from importlib import metadata
from pathlib import Path

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from prb_estimator.core.bagfile.errors import BagError
from prb_estimator.ros.bag.reader import msg_class
from prb_estimator.core.bagfile.topics import (DEFAULT_TOPICS, TopicSpec, default_topics, match,
                                               normalize_namespace, resolve)
from prb_estimator.ros.bag.writer import BagWriter, qos_from_profile

# what the recorder logs once it knows a publisher of a topic it subscribes to (a bring-up can
# wait for it before the publisher starts: DDS discovery on a busy machine can take seconds)
PUBLISHER_SEEN = 'publisher known:'
# the source tree of the package (a checkout: package.xml and .git beside prb_estimator/)
SOURCE_ROOT = Path(__file__).resolve().parents[3]
UNKNOWN = 'unknown'


def package_version() -> str:
    """Return the version of this package: its checkout's package.xml, else the installed one."""
    try:
        v = ET.parse(SOURCE_ROOT / 'package.xml').getroot().findtext('version')
        if v and v.strip():
            return v.strip()
    except (OSError, ET.ParseError):
        pass
    try:
        return metadata.version('prb_estimator')
    except metadata.PackageNotFoundError:
        return UNKNOWN


def git_commit(root: Path = SOURCE_ROOT) -> str:
    """
    Return the commit checked out in `root` when it is a git checkout, else 'unknown'.

    Read from the repository's files (HEAD, the ref it names, packed-refs; a worktree's .git file
    and its commondir), without running git. Uncommitted changes are not seen.
    """
    try:
        dot = root / '.git'
        if dot.is_file():                        # a worktree or submodule: "gitdir: <path>"
            text = dot.read_text().strip()
            if not text.startswith('gitdir:'):
                return UNKNOWN
            gitdir = (root / text[len('gitdir:'):].strip()).resolve()
        elif dot.is_dir():
            gitdir = dot
        else:
            return UNKNOWN
        head = (gitdir / 'HEAD').read_text().strip()
        if not head.startswith('ref:'):
            return head if re.fullmatch(r'[0-9a-f]{40,64}', head) else UNKNOWN
        ref = head[len('ref:'):].strip()
        common = gitdir
        if (gitdir / 'commondir').is_file():
            common = (gitdir / (gitdir / 'commondir').read_text().strip()).resolve()
        for d in (gitdir, common):
            if (d / ref).is_file():
                sha = (d / ref).read_text().strip()
                return sha if re.fullmatch(r'[0-9a-f]{40,64}', sha) else UNKNOWN
        if (common / 'packed-refs').is_file():
            for line in (common / 'packed-refs').read_text().splitlines():
                parts = line.split()
                if len(parts) == 2 and parts[1] == ref:
                    return parts[0]
    except OSError:
        pass
    return UNKNOWN


def package_provenance() -> dict:
    """Return the custom_data naming this package: version and git commit ('unknown' if none)."""
    return {'prb_estimator_version': package_version(), 'prb_estimator_git_commit': git_commit()}


def _specs(topics, images: bool, markers: bool) -> list[TopicSpec]:
    """
    Return TopicSpecs from None (docs/interfaces.md's topics), names, (name, type) pairs or specs.

    A bare name takes its type from DEFAULT_TOPICS when listed there, else from the graph.
    """
    if topics is None:
        return default_topics(images=images, markers=markers)
    known = {t.name: t for t in DEFAULT_TOPICS}
    out = []
    for t in topics:
        if isinstance(t, TopicSpec):
            out.append(t)
        elif isinstance(t, (tuple, list)):
            out.append(TopicSpec(str(t[0]), str(t[1])))
        else:
            name = str(t)
            spec = known.get(name) or known.get(name.lstrip('/'))
            if spec is None:        # one index of a listed pattern: its type and latching
                like = next((k for k in DEFAULT_TOPICS if k.is_pattern
                             and match(k.name, resolve(name), '') is not None), None)
                spec = TopicSpec(name, like.type, like.group, like.latched) if like else \
                    TopicSpec(name, '')
            out.append(spec)
    return out


class BagRecorder:
    """
    Record into `out_path` (a new bag directory) on `node` (spun by the caller).

    `topics`: None for the docs/interfaces.md topics (camera images with images=True, markers with
    markers=True), or a list of names (relative ones resolved in `namespace`; ``{i}`` matches
    any index, ``**`` any names), (name, type) pairs or TopicSpecs. `custom_data` goes into the
    bag's metadata over :func:`package_provenance`. Call :meth:`close` to finish the bag.
    """

    def __init__(self, node, out_path, topics=None, namespace: str = '', *, images: bool = False,
                 markers: bool = False, storage: str = 'mcap', depth: int = 100,
                 discovery_period: float = 0.25,
                 flush_period: float = 1.0, custom_data: dict | None = None,
                 compression: str = 'none', on_written=None, message_info: bool = True):
        self.node = node
        # whether the executor hands the middleware's message info to raw callbacks (rclpy's
        # EventsExecutor does not): without it, log time is when the callback takes the message
        self.message_info = bool(message_info)
        self.on_written = on_written          # called (topic, bytes) after each message is written
        self._clock = node.get_clock()
        self.namespace = normalize_namespace(namespace)
        self.specs = _specs(topics, images, markers)
        self.depth = int(depth)
        self.writer = BagWriter(out_path, storage=storage,
                                custom_data={**package_provenance(), **(custom_data or {})},
                                compression=compression)
        self.path = self.writer.path
        self._subs: dict[str, object] = {}
        self._relax: set[str] = set()      # topics to resubscribe best effort / volatile
        self._ahead: dict[str, str] = {}   # subscribed ahead, not yet in the bag: their types
        self._publishers_seen: set[str] = set()    # topics whose publishers it has discovered
        self._warned: set[str] = set()
        self._lock = threading.Lock()
        self.closed = False
        self._timers = [node.create_timer(discovery_period, self.discover)]
        if flush_period:
            self._timers.append(node.create_timer(flush_period, self.writer.flush))
        self._subscribe_ahead()
        self.discover()

    # -- discovery --------------------------------------------------------------------------------
    def _spec_for(self, topic: str) -> TopicSpec | None:
        for s in self.specs:
            if match(s.name, topic, self.namespace) is not None:
                return s
        return None

    def _warn(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.node.get_logger().warn(text)

    def _subscribe_ahead(self) -> None:
        """
        Subscribe now, before any publisher exists, to every named topic of a known type.

        Reliable and volatile (what the package's streams offer), so that a publisher that
        starts later is matched as it appears and its first messages are recorded too; the
        offered QoS is stored when its first message arrives. Latched topics wait for their
        publishers (a transient-local subscription would not match a volatile one), and a
        best-effort publisher makes it resubscribe best effort (`_incompatible`).
        """
        for spec in self.specs:
            if spec.is_pattern or not spec.type or spec.latched:
                continue
            cls = msg_class(spec.type)
            if cls is None:
                continue
            topic = resolve(spec.name, self.namespace)
            with self._lock:
                if topic not in self._subs:
                    self._ahead[topic] = spec.type
                    self._create(topic, cls, QoSProfile(
                        history=HistoryPolicy.KEEP_LAST, depth=self.depth,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE))

    def _add_ahead(self, topic: str) -> bool:
        """Add a topic subscribed ahead to the bag with its publishers' offers; False if not."""
        msgtype = self._ahead.pop(topic)
        if self.writer.has(topic):
            return True
        infos = [i for i in self.node.get_publishers_info_by_topic(topic)
                 if i.topic_type == msgtype]
        try:
            self.writer.add_topic(topic, msgtype, [qos_from_profile(i.qos_profile)
                                                   for i in infos])
        except BagError as exc:
            self._warn(topic, f'{exc}: not recorded')
            return False
        return True

    def discover(self) -> None:
        """Subscribe to every wanted topic that has a publisher now (called periodically)."""
        if self.closed:
            return
        for topic, types in self.node.get_topic_names_and_types():
            spec = self._spec_for(topic)
            if spec is None:
                continue
            if topic in self._subs and topic not in self._relax:
                if topic not in self._publishers_seen:
                    self._note_publishers(topic)
                continue
            msgtype = spec.type or types[0]
            if msgtype not in types:
                self._warn(topic, f'{topic} has type {types}, expected {msgtype}: not recorded')
                continue
            cls = msg_class(msgtype)
            if cls is None:
                self._warn(topic, f'{topic}: type {msgtype} cannot be imported here: not recorded')
                continue
            infos = [i for i in self.node.get_publishers_info_by_topic(topic)
                     if i.topic_type == msgtype]
            if not infos:
                continue                   # only subscribers so far
            with self._lock:
                self._subscribe(topic, msgtype, cls, infos)
            if topic not in self._publishers_seen:
                self._publishers_seen.add(topic)
                self.node.get_logger().info(f'{PUBLISHER_SEEN} {topic}')

    def _note_publishers(self, topic: str) -> None:
        """Log once that a publisher of a subscribed topic is known (PUBLISHER_SEEN)."""
        if self.node.get_publishers_info_by_topic(topic):
            self._publishers_seen.add(topic)
            self.node.get_logger().info(f'{PUBLISHER_SEEN} {topic}')

    def _subscribe(self, topic, msgtype, cls, infos) -> None:
        relax = topic in self._relax
        if relax:
            self.node.destroy_subscription(self._subs.pop(topic))
            self._relax.discard(topic)
        offers = [i.qos_profile for i in infos]
        self._ahead.pop(topic, None)
        if not self.writer.has(topic):
            try:
                self.writer.add_topic(topic, msgtype, [qos_from_profile(q) for q in offers])
            except BagError as exc:
                self._warn(topic, f'{exc}: not recorded')
                return
        reliable = not relax and all(q.reliability == ReliabilityPolicy.RELIABLE for q in offers)
        latched = not relax and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                    for q in offers)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.depth,
                         reliability=ReliabilityPolicy.RELIABLE if reliable
                         else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                         else DurabilityPolicy.VOLATILE)
        self._create(topic, cls, qos)

    def _create(self, topic: str, cls, qos: QoSProfile) -> None:
        events = SubscriptionEventCallbacks(incompatible_qos=functools.partial(self._incompatible,
                                                                               topic))
        if self.message_info:
            callback = functools.partial(self._on_message, topic)
        else:
            def callback(data, topic=topic):
                self._on_message(topic, data, None)
        self._subs[topic] = self.node.create_subscription(cls, topic, callback, qos,
                                                          event_callbacks=events, raw=True)

    def _incompatible(self, topic, _event) -> None:
        """Resubscribe best effort/volatile: a publisher appeared whose QoS does not match ours."""
        self._warn(f'qos:{topic}', f'{topic}: a publisher with an incompatible QoS appeared; '
                                   'resubscribing best effort / volatile')
        self._relax.add(topic)

    def _on_message(self, topic: str, data: bytes, info: dict | None) -> None:
        """
        Write one message with its log time.

        Log time = when the middleware received the message (not when the executor got to the
        callback: a backlog would reorder topics), or, without message info, when the callback
        took it; the node clock under simulated time.
        """
        t = info.get('received_timestamp') if isinstance(info, dict) else None
        sent = info.get('source_timestamp') if isinstance(info, dict) else None
        if not t or self._clock.ros_time_is_active:
            t, sent = self._clock.now().nanoseconds, None
        if topic in self._ahead and not self._add_ahead(topic):
            return
        self.writer.write(topic, data, t, publish_ns=sent)
        if self.on_written is not None:
            self.on_written(topic, data)

    # -- state ------------------------------------------------------------------------------------
    @property
    def topics(self) -> list[str]:
        """Topics subscribed so far."""
        return sorted(self._subs)

    @property
    def counts(self) -> dict[str, int]:
        return dict(self.writer.counts)

    def recording(self, names) -> bool:
        """Tell whether every one of `names` (resolved in the namespace) is subscribed."""
        return all(resolve(n, self.namespace) in self._subs for n in names)

    def close(self, destroy_entities: bool = False) -> None:
        """
        Stop recording and finish the bag (metadata.yaml, MCAP summary).

        Idempotent.

        Messages arriving after this are dropped. The subscriptions and timers stay on the node
        (they go with it) unless destroy_entities=True: destroying them while another thread
        spins the node races in rclpy ("destruction was requested"), so only ask for it when
        nothing spins the node concurrently.
        """
        with self._lock:
            if self.closed:
                return
            self.closed = True
            if destroy_entities:
                for t in self._timers:
                    self.node.destroy_timer(t)
                for sub in self._subs.values():
                    self.node.destroy_subscription(sub)
        self.writer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def summary(self) -> str:
        c = self.counts
        lines = [f'{self.path}: {sum(c.values())} message(s), {self.writer.bytes / 1e6:.2f} MB on '
                 f'{len(c)} topic(s)']
        lines += [f'  {t:40s} {n:8d}' for t, n in sorted(c.items())]
        return '\n'.join(lines)
