"""
Node parameters declared from the node's schema (prb_estimator.core.parameters).

Each parameter gets a descriptor (description, unit, choices, size, range) and the schema's
checks, at declaration and at every runtime change.

Every node that declares its schema here also publishes its parameters on ``~/parameters``
(:class:`ParameterSnapshot`): a std_msgs/String, reliable, transient local, depth 1 (latched),
whose ``data`` is a ROS 2 params file of the node alone,
``{'/ns/node': {'ros__parameters': {name: value, ...}}}`` (dotted names nested as ``ros2 param
dump`` writes them): every schema parameter and ``use_sim_time`` as the node applied them after
start-up, published again after every accepted change. A bag of the graph thus holds what each
node ran with, and the one loader (prb_estimator.core.parameters ``load``) reads the text as a
params file (:func:`load_snapshot`).
"""
from __future__ import annotations

import sys
import tempfile
import threading
import zlib
from pathlib import Path

import yaml
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterValueException, ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from prb_estimator.core.parameters import files as param_files
from prb_estimator.core.parameters.schema import NodeSchema, Param, ParameterError

PARAMETERS_TOPIC = '~/parameters'
# latched: a subscriber (a recorder) that comes late still gets the newest snapshot
SNAPSHOT_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL,
                          history=HistoryPolicy.KEEP_LAST)
# rclpy's parameters kept in the snapshot besides the schema's (the loader ignores it)
SNAPSHOT_EXTRA = ('use_sim_time',)


def _descriptor(p: Param, dynamic: bool = False) -> ParameterDescriptor:
    extra = []
    if p.unit:
        extra.append(f'unit: {p.unit}')
    if p.choices:
        extra.append('one of: ' + ', '.join(repr(c) for c in p.choices))
    if p.size is not None:
        extra.append(f'{p.size} values')
    d = ParameterDescriptor(description=p.description, read_only=p.read_only,
                            additional_constraints='; '.join(extra),
                            dynamic_typing=dynamic or _dynamic(p))
    if p.range is not None and p.type in ('integer', 'double'):
        lo, hi = p.range
        if p.type == 'integer':
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
        else:
            d.floating_point_range = [
                FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    return d


def _dynamic(p: Param) -> bool:
    """
    Tell whether `p` is declared with dynamic typing (the schema checks the type).

    A 'number' (scalar or list) is, and so is a list whose default is empty, since rclpy types
    every empty list as a byte array.
    """
    return p.type == 'number' or (p.is_array and not p.default)


def _widen_override(node: Node, p: Param) -> bool:
    """
    Retype a params-file override of `p` as the loader reads it.

    An integer (or integer list) for a double parameter becomes a double (rcl types a bare 16
    as an integer and rclpy would refuse it); an empty list becomes an empty list (True:
    declare it with dynamic typing, since rclpy types an empty list as a byte array).
    """
    overrides = getattr(node, '_parameter_overrides', None)
    ov = overrides.get(p.name) if isinstance(overrides, dict) else None
    if ov is None:
        return False
    if ov.type_ == Parameter.Type.NOT_SET and p.is_array:
        # an empty YAML list ([]) arrives unset (rcl cannot type it): it is the empty list
        overrides[p.name] = Parameter(p.name, value=[])
        return True
    if p.type == 'double' and ov.type_ == Parameter.Type.INTEGER:
        overrides[p.name] = Parameter(p.name, Parameter.Type.DOUBLE, float(ov.value))
    elif p.type == 'double[]' and ov.type_ == Parameter.Type.INTEGER_ARRAY:
        overrides[p.name] = Parameter(p.name, Parameter.Type.DOUBLE_ARRAY,
                                      [float(v) for v in ov.value])
    return False


def declare_parameters(node: Node, params) -> dict:
    """
    Declare every parameter with a descriptor; return {name: value}.

    A bad override (wrong type, size, choice or range) raises ParameterError with a message that
    says which and why.
    """
    values = {}
    for p in params:
        default = list(p.default) if p.is_array else p.default
        empty = _widen_override(node, p)
        try:
            node.declare_parameter(p.name, default, _descriptor(p, dynamic=empty))
        except InvalidParameterValueException as exc:
            raise ParameterError(f'parameter {p.name!r} refused: {exc}') from exc
        except Exception as exc:  # wrong type from a params file
            raise ParameterError(
                f'parameter {p.name!r} refused ({p.description}): {exc}') from exc
        try:
            value = node.get_parameter(p.name).value
        except ParameterUninitializedException:
            # an empty YAML list ([]) arrives unset: rcl's parser cannot give it a type
            if not p.is_array:
                raise ParameterError(
                    f'parameter {p.name!r} has no value ({p.description})') from None
            value = []
        values[p.name] = p.check(value)
    return values


def declare_schema(node: Node, schema: NodeSchema, argv=None) -> dict:
    """
    Declare the node's parameters from its schema; return {name: value}.

    Runs the cross-parameter checks, and logs where each value named in ``schema.logged`` came
    from when it is not the default (file or override, by the one loader reading the same
    command line).
    """
    values = declare_parameters(node, schema.params)
    schema.cross_check(values)
    log_provenance(node, schema, values, sys.argv if argv is None else argv)
    node.parameter_snapshot = ParameterSnapshot(node, schema, values)
    return values


def log_provenance(node: Node, schema: NodeSchema, values: dict, argv) -> None:
    """Log the source of each logged non-default value, and every name the node lacks."""
    try:
        files, over, _, _ = param_files.ros_args(argv)
        loaded = param_files.load(schema, files, over, namespace=node.get_namespace(),
                                  node=node.get_name(), strict=False)
    except (ParameterError, OSError) as exc:
        node.get_logger().warn(f'cannot trace parameter sources: {exc}')
        return
    log = node.get_logger()
    for name, src in loaded.unknown:
        log.warn(f'{src} sets {name!r}, which {schema.node} does not have (ignored)')
    for name in schema.logged:
        src = loaded.sources.get(name, 'default')
        if src != 'default' and values[name] != schema[name].default:
            log.info(f'{name} = {values[name]} (from {src})')


def merge_parameter_changes(values: dict, params, specs) -> tuple[dict | None, str]:
    """
    Apply the changes `params` (rclpy Parameters) to the node's values after the schema's checks.

    `specs` is a NodeSchema (every value and the cross-parameter checks) or a list of Param
    (those values only). Return (merged values, ''), or (None, reason) when one is refused.
    """
    changes = {prm.name: prm.value for prm in params}
    try:
        if isinstance(specs, NodeSchema):
            # names outside the schema are rclpy's (qos_overrides.*, use_sim_time)
            ours = {k: v for k, v in changes.items() if k in specs}
            return specs.apply(values, ours, allow_read_only=True), ''
        merged = dict(values)
        spec = {p.name: p for p in specs}
        for name, v in changes.items():
            merged[name] = spec[name].check(v) if name in spec else v
        return merged, ''
    except ParameterError as exc:
        return None, str(exc)


# -- the ~/parameters snapshot --------------------------------------------------------------------
class _SnapshotDumper(yaml.SafeDumper):
    """Block mappings, lists on one line (as the shipped config files write them)."""


_SnapshotDumper.add_representer(
    list, lambda d, v: d.represent_sequence('tag:yaml.org,2002:seq', v, flow_style=True))
_SnapshotDumper.add_representer(
    tuple, lambda d, v: d.represent_sequence('tag:yaml.org,2002:seq', list(v), flow_style=True))


def _plain(value):
    """Return `value` as YAML-safe Python (rclpy's array.array and numpy values as lists)."""
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    if hasattr(value, 'tolist'):
        return _plain(value.tolist())
    if hasattr(value, '__iter__') and not isinstance(value, (bytes, dict)):
        return [_plain(v) for v in value]
    return value


def snapshot_yaml(fqn: str, values: dict) -> str:
    """
    Return the params-file text of node `fqn` ('/ns/node') with `values` ({dotted name: value}).

    ``{fqn: {'ros__parameters': {...}}}``, the names in the order given, a dotted name nested
    (``lab.coil_length`` under ``lab:``), floats in their shortest exact form (they read back as
    the same doubles).
    """
    tree: dict = {}
    for name, value in values.items():
        *groups, leaf = name.split('.')
        at = tree
        for g in groups:
            at = at.setdefault(g, {})
        at[leaf] = _plain(value)
    return yaml.dump({fqn: {'ros__parameters': tree}}, Dumper=_SnapshotDumper,
                     sort_keys=False, default_flow_style=False, allow_unicode=True,
                     width=1 << 30)


def snapshot_digest(data: str) -> int:
    """Return the CRC-32 of a snapshot's text (how estimator_node's record names a snapshot)."""
    return zlib.crc32(data.encode('utf-8'))


def snapshot_node(data: str) -> str:
    """Return the fully qualified node name ('/ns/node') a snapshot's text is for."""
    try:
        doc = yaml.safe_load(data)
    except yaml.YAMLError as exc:
        raise ParameterError(f'parameter snapshot is not YAML: {exc}') from None
    if not isinstance(doc, dict) or len(doc) != 1:
        raise ParameterError('parameter snapshot must hold one node section '
                             "({'/ns/node': {'ros__parameters': ...}})")
    return str(next(iter(doc)))


def load_snapshot(schema: NodeSchema, data: str, overrides=None,
                  strict: bool = True) -> param_files.Loaded:
    """
    Load a snapshot's text through the one loader, as a params file of the node it names.

    `overrides` ({name: value} or ['name:=value', ...]) apply on top. Raises ParameterError as
    the loader does.
    """
    fqn = snapshot_node(data)
    ns, _, name = fqn.rpartition('/')
    with tempfile.TemporaryDirectory(prefix='prb_params_') as tmp:
        path = Path(tmp) / f'{name}_parameters.yaml'
        path.write_text(data)
        loaded = param_files.load(schema, [path], overrides, namespace=ns or '/', node=name,
                                  strict=strict)
    for k, src in loaded.sources.items():          # name the snapshot, not the temporary file
        if src not in ('default', 'override'):
            loaded.sources[k] = f'snapshot of {fqn}'
    return loaded


class ParameterSnapshot:
    """
    A node's ``~/parameters`` publisher: its parameter values as a params file, latched.

    Made by :func:`declare_schema` (so every node of the package has one, managed drivers
    included: the publisher is a plain one, publishing in every lifecycle state). Published at
    once and again after every accepted change of a schema parameter or ``use_sim_time``
    (rclpy's post-set callback: only changes every on-set callback accepted). `data` is the text
    last published, `digest` its CRC-32.
    """

    def __init__(self, node: Node, schema: NodeSchema, values: dict):
        self.node, self.schema = node, schema
        self.fqn = node.get_fully_qualified_name()
        self.values = {p.name: values[p.name] for p in schema.params}
        for name in SNAPSHOT_EXTRA:
            if node.has_parameter(name):
                self.values[name] = node.get_parameter(name).value
        self._lock = threading.Lock()
        # Node's own create_publisher: not a lifecycle publisher (it publishes while inactive)
        self.publisher = Node.create_publisher(node, String, PARAMETERS_TOPIC, SNAPSHOT_QOS)
        self.data, self.digest = '', 0
        self.publish()
        node.add_post_set_parameters_callback(self._after_set)

    def publish(self) -> None:
        with self._lock:
            self.data = snapshot_yaml(self.fqn, self.values)
            self.digest = snapshot_digest(self.data)
            self.publisher.publish(String(data=self.data))

    def _after_set(self, params) -> None:
        """Take the accepted changes into the snapshot and publish it (one per request)."""
        changed = False
        for prm in params:
            if prm.name in self.schema:
                try:
                    self.values[prm.name] = self.schema[prm.name].check(prm.value)
                except ParameterError:
                    self.values[prm.name] = _plain(prm.value)
                changed = True
            elif prm.name in SNAPSHOT_EXTRA:
                self.values[prm.name] = prm.value
                changed = True
        if changed:
            self.publish()
