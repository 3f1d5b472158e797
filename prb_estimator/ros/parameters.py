"""
Node parameters declared from the node's schema (prb_estimator.core.parameters).

Each parameter gets a descriptor (description, unit, choices, size, range) and the schema's
checks, at declaration and at every runtime change.
"""
from __future__ import annotations

import sys

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterValueException, ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from prb_estimator.core.parameters import files as param_files
from prb_estimator.core.parameters.schema import NodeSchema, Param, ParameterError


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
