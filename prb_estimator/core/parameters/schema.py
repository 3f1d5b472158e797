"""
Declare node parameters without ROS (in the spirit of generate_parameter_library).

A :class:`NodeSchema` lists a node's :class:`Param` entries (name, type, unit, default, range or
choices, fixed size, read-only, description) and its cross-parameter checks. From it come the
node's declarations and runtime validation (prb_estimator.ros.parameters), the one loader of
params files (prb_estimator.core.parameters.files), the generated config/*.yaml and
docs/parameters.md.

Adding a parameter to a node is one ``Param(...)`` line in that node's schema module.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Any, Callable

from prb_estimator.core.estimation import plausibility

try:
    from numpy import bool_ as np_bool
except ImportError:  # pragma: no cover
    np_bool = bool

TYPES = ('bool', 'integer', 'double', 'string', 'bool[]', 'integer[]', 'double[]', 'string[]',
         'number')
# 'number': a double or a list of doubles (declared with dynamic typing), e.g. max_current


class ParameterError(ValueError):
    """A parameter value was refused; the message names the parameter and the reason."""


def _type_of(default) -> str:
    if isinstance(default, bool):
        return 'bool'
    if isinstance(default, int):
        return 'integer'
    if isinstance(default, float):
        return 'double'
    if isinstance(default, str):
        return 'string'
    if isinstance(default, (list, tuple)):
        if not default:
            return 'double[]'         # an empty list has no type of its own
        return _type_of(default[0]) + '[]'
    raise TypeError(f'no ROS parameter type for {default!r}')


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _is_list(v) -> bool:
    """Tell whether `v` is a list, tuple, array.array (rclpy's arrays) or 1-D numpy array."""
    return (
        not isinstance(v, (str, bytes, dict)) and hasattr(v, '__len__') and hasattr(v, '__iter__')
    )


def _yaml_number_hint(value) -> str:
    """Return a hint when YAML 1.1 read a number as text (3.5e8: no dot, unsigned exponent)."""
    try:
        float(value) if isinstance(value, str) else None
    except ValueError:
        return ''
    return (
        f'; YAML reads {value} as text: write a number with a dot and a signed exponent, e.g. '
        '350.0e+6'
        if isinstance(value, str)
        else ''
    )


@dataclass(frozen=True)
class Param:
    """
    One declared parameter.

    `range` is inclusive (lo, hi) and applies to every element of a list; `choices` are the allowed
    values of a string; `size` is the fixed length of a list; `example` is a value shown, commented
    out, in the config file where the default is an empty list (which a params file cannot type).
    """

    name: str
    default: Any
    description: str
    range: tuple | None = None
    read_only: bool = False
    unit: str = ''
    choices: tuple = ()
    size: int | None = None
    type: str = ''
    example: Any = None

    def __post_init__(self):
        t = self.type or _type_of(self.default)
        if t not in TYPES:
            raise TypeError(f'{self.name}: unknown parameter type {t!r}')
        object.__setattr__(self, 'type', t)
        if isinstance(self.default, tuple):
            object.__setattr__(self, 'default', list(self.default))
        object.__setattr__(self, 'choices', tuple(self.choices))
        self.check(self.default)       # a schema whose default it refuses is a bug
        if self.default == [] and self.example is None:
            # ROS 2 cannot type an empty list: the config file shows an example, commented out
            raise TypeError(f'{self.name}: an empty-list default needs an example')
        if self.example is not None:
            object.__setattr__(self, 'example', self.check(self.example))

    @property
    def is_array(self) -> bool:
        return self.type.endswith('[]')

    def coerce(self, value):
        """
        Return `value` in this parameter's type; ParameterError when it has another type.

        Integers are accepted for doubles, a tuple for a list.
        """
        t = self.type
        bad = ParameterError(
            f'parameter {self.name!r}: {value!r} is not of type {t} ({self.description})'
            + _yaml_number_hint(value)
        )
        if t == 'number':
            if _is_number(value):
                return float(value)
            if _is_list(value) and len(value) and all(_is_number(v) for v in value):
                return [float(v) for v in value]
            raise bad
        if t.endswith('[]'):
            if not _is_list(value):
                raise bad
            return [self._scalar(t[:-2], v, bad) for v in value]
        return self._scalar(t, value, bad)

    @staticmethod
    def _scalar(t: str, v, bad):
        if t == 'bool' and isinstance(v, (bool, np_bool)):
            return bool(v)
        if t == 'integer' and isinstance(v, numbers.Integral) and not isinstance(v, bool):
            return int(v)
        if t == 'double' and _is_number(v):
            return float(v)
        if t == 'string' and isinstance(v, str):
            return v
        raise bad

    def check(self, value):
        """Return the value coerced and checked: type, size, range, choices (ParameterError)."""
        v = self.coerce(value)
        vals = v if isinstance(v, list) else [v]
        if self.size is not None and isinstance(v, list) and len(v) != self.size:
            raise ParameterError(
                f'parameter {self.name!r} needs {self.size} values, got {len(v)} '
                f'({self.description})'
            )
        for x in vals:
            if isinstance(x, float) and not math.isfinite(x):
                raise ParameterError(f'parameter {self.name!r}: {x} is not finite')
            if (
                self.range is not None
                and _is_number(x)
                and not (self.range[0] <= x <= self.range[1])
            ):
                raise ParameterError(
                    f'parameter {self.name!r}: {x} is outside [{self.range[0]}, {self.range[1]}]'
                    f'{" " + self.unit if self.unit else ""} ({self.description})'
                )
            if self.choices and x not in self.choices:
                raise ParameterError(f'parameter {self.name!r}: {x!r} is not one of '
                                     f'{", ".join(repr(c) for c in self.choices)}')
        return v


Check = Callable[[dict], None]     # raises ValueError (or ParameterError) with the reason


@dataclass
class NodeSchema:
    """
    A node's parameters and cross-parameter checks.

    `checks` see the whole value dict and raise ValueError with a reason; `header` is the comment
    on top of the generated config file, `config` its file name in config/ (None: no shipped file;
    the file carries the defaults); `logged` names the values whose origin (file or override) the
    node logs at start-up.
    """

    node: str
    params: list
    checks: list = field(default_factory=list)
    header: str = ''
    config: str | None = None
    logged: tuple = ()

    def __post_init__(self):
        names = [p.name for p in self.params]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f'{self.node}: parameters declared twice: {dup}')
        self._by_name = {p.name: p for p in self.params}
        unknown = [n for n in self.logged if n not in self]
        if unknown:
            raise ValueError(f'{self.node}: logged names unknown parameters {unknown}')

    def __getitem__(self, name: str) -> Param:
        return self._by_name[name]

    def __contains__(self, name: str) -> bool:
        return name in self._by_name

    def __iter__(self):
        return iter(self.params)

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.params]

    def defaults(self) -> dict:
        return {
            p.name: (list(p.default) if isinstance(p.default, list) else p.default)
            for p in self.params
        }

    def check_all(self, values: dict) -> dict:
        """Every value checked, then the cross-parameter checks; returns the coerced dict."""
        out = {}
        for name, v in values.items():
            out[name] = self[name].check(v) if name in self else v
        self.cross_check(out)
        return out

    def cross_check(self, values: dict) -> None:
        for chk in self.checks:
            try:
                chk(values)
            except ParameterError:
                raise
            except ValueError as exc:
                raise ParameterError(str(exc)) from exc

    def apply(self, values: dict, changes: dict, allow_read_only: bool = False) -> dict:
        """
        Return `values` with `changes` applied (the runtime rule of ``ros2 param set``).

        Unknown and read-only names are refused, each value is checked, then the cross checks run
        on the result. Raises ParameterError; `values` is not modified.
        """
        merged = dict(values)
        for name, v in changes.items():
            if name not in self:
                raise ParameterError(f'{self.node} has no parameter {name!r}')
            p = self[name]
            if p.read_only and not allow_read_only:
                raise ParameterError(
                    f'parameter {name!r} is read-only: restart the node to change it'
                )
            merged[name] = p.check(v)
        self.cross_check(merged)
        return merged

    def subset(self, names, read_only: bool | None = None) -> list:
        """Return copies of the named params (optionally all read-only) for a node sharing them."""
        from dataclasses import replace
        out = [self[n] for n in names]
        return [replace(p, read_only=read_only) if read_only is not None else p for p in out]


# The managed drivers' (prb_estimator.ros.managed_driver) one lifecycle parameter.
START_ACTIVE = Param(
    'start_active',
    True,
    'configure and activate at start (standalone and demo convenience); '
    'false: stay unconfigured until a lifecycle manager or `ros2 lifecycle set` brings the node '
    'up (recommended on a real rig)',
    read_only=True,
)


def stamp_window_params(inputs: str, refused: str = 'rejected', clock: str = "the node's clock",
                        read_only: bool = True, zero_unchecked: bool = True) -> list:
    """
    Return the two parameters of a stamp window: max_stamp_age and max_stamp_lead.

    `inputs` names what is checked ("a field_command or tip_pose"), `refused` what befalls one
    outside, `clock` what the stamps are compared with; `zero_unchecked`: a zero stamp means
    not stamped (else it is checked as any stamp).
    """
    zero = ' (a zero stamp is not stamped)' if zero_unchecked else ''
    return [
        Param('max_stamp_age', plausibility.MAX_STAMP_AGE, f'plausibility: {inputs} stamped more '
              f'than this behind {clock} is {refused}{zero}; 0 = not checked', (0.0, 1.0e9),
              read_only=read_only, unit='s'),
        Param('max_stamp_lead', plausibility.MAX_STAMP_LEAD, f'plausibility: {inputs} stamped '
              f'more than this ahead of {clock} is {refused}; 0 = not checked', (0.0, 1.0e9),
              read_only=read_only, unit='s'),
    ]
