"""One parameter mechanism for every node: a table of :class:`Param` declares, checks and
documents a node's parameters (the role generate_parameter_library plays for C++ nodes).

A node is built with ``automatically_declare_parameters_from_overrides=True`` so every name
the user gave (``-p``, ``--params-file``) is visible through the public API; :func:`declare`
then refuses a name outside the table, checks each value against the table (type, range,
choices, finite), and declares it with a descriptor (read-only unless ``dynamic``), so
``ros2 param describe/dump/set`` see the same rules. Errors are one :class:`ParamError`
line naming the parameter and what is allowed; the node exits with code 1 before opening
anything.
"""
from __future__ import annotations

import dataclasses
import difflib
import functools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult)
from rclpy.node import Node

# rclpy declares these itself on every node
_RCLPY_OWN = ('use_sim_time', 'start_type_description_service')
_RCLPY_PREFIXES = ('qos_overrides.',)
_KINDS = ('bool', 'int', 'float', 'str', 'int_list', 'float_list', 'str_list', 'topic')


class ParamError(ValueError):
    """One line naming the parameter and its allowed values (the node exits with code 1)."""


@dataclasses.dataclass(frozen=True)
class Param:
    """One parameter: name, default (the only place it is defined), description, rules."""

    name: str
    default: Any
    description: str
    range: tuple[float, float] | None = None   # inclusive; numbers and number lists
    choices: tuple[str, ...] = ()
    dynamic: bool = False                      # settable at run time (else read-only)
    kind: str = ''                             # '' = from the default; 'topic' = a topic name
    # a rule of the value's own beyond the range: raises ValueError with the whole line
    rule: Callable[[Any], None] | None = dataclasses.field(default=None, compare=False)

    def __post_init__(self) -> None:
        if not self.kind:
            object.__setattr__(self, 'kind', _kind_of(self.default))
        assert self.kind in _KINDS, self

    def allowed(self) -> str:
        """What the parameter accepts, in words."""
        if self.choices:
            return 'one of ' + ', '.join(self.choices)
        words = {'bool': 'true or false', 'int': 'an integer', 'float': 'a finite number',
                 'str': 'a string', 'topic': 'a valid ROS topic name',
                 'int_list': 'a list of integers', 'float_list': 'a list of finite numbers',
                 'str_list': 'a list of strings'}[self.kind]
        if self.range is not None:
            low, high = self.range
            words += f' in [{low:g}, {high:g}]'
        return words


def _kind_of(default: Any) -> str:
    if isinstance(default, bool):
        return 'bool'
    if isinstance(default, int):
        return 'int'
    if isinstance(default, float):
        return 'float'
    if isinstance(default, str):
        return 'str'
    if isinstance(default, (list, tuple)) and default:
        return _kind_of(default[0]) + '_list'
    raise TypeError(f'give Param.kind for a default of {default!r}')


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + f'... ({len(text)} characters)'


def _an_allowed_integer(param: Param, kind: str, value: Any) -> bool:
    """An integer given for a float whose value as a float would be allowed."""
    if kind != 'float' or not isinstance(value, int) or isinstance(value, bool):
        return False
    if param.range is not None and not param.range[0] <= value <= param.range[1]:
        return False
    try:
        if param.rule is not None:
            param.rule(float(value))
    except ValueError:
        return False
    return True


def _allowed(param: Param, kind: str, value: Any) -> bool:
    try:
        _scalar(param, kind, value)
    except ParamError:
        return False
    return True


def _scalar(param: Param, kind: str, value: Any) -> Any:
    """The value converted to ``kind``, or raise ParamError."""
    ok = {'bool': isinstance(value, bool),
          'int': isinstance(value, int) and not isinstance(value, bool),
          # as rclpy does at run time: 2 is an integer, write 2.0
          'float': isinstance(value, float),
          'str': isinstance(value, str)}[kind]
    if ok and kind == 'float':
        value = float(value)
        ok = math.isfinite(value)
    if ok and param.range is not None and kind in ('int', 'float'):
        ok = param.range[0] <= value <= param.range[1]
    if ok and param.choices:
        ok = value in param.choices
    if not ok and _an_allowed_integer(param, kind, value):
        raise ParamError(f'{param.name}: {value} is an integer, the parameter a float: write '
                         f'{value}.0 (allowed {param.allowed()})')
    if not ok:
        raise ParamError(f'{param.name}: allowed {param.allowed()}, got {_short(value)}')
    if param.rule is not None:
        try:
            param.rule(value)
        except ValueError as err:
            raise ParamError(str(err)) from None
    return value


def check(param: Param, value: Any, topic_check: Callable[[str], None] | None = None) -> Any:
    """``value`` normalised (tuples and arrays as lists) or ParamError."""
    if param.kind.endswith('_list'):
        if not isinstance(value, (list, tuple)) and type(value).__name__ != 'array':
            raise ParamError(f'{param.name}: allowed {param.allowed()}, got {_short(value)}')
        kind = param.kind[:-len('_list')]
        try:
            return [_scalar(param, kind, v) for v in value]
        except ParamError:
            integers = [_an_allowed_integer(param, kind, v) for v in value]
            if any(integers) and all(i or _allowed(param, kind, v)
                                     for i, v in zip(integers, value)):
                fixed = [float(v) for v in value]
                raise ParamError(f'{param.name}: {_short(list(value))} holds integers, the '
                                 f'parameter floats: write {_short(fixed)} (allowed '
                                 f'{param.allowed()})') from None
            raise ParamError(f'{param.name}: allowed {param.allowed()}, '
                             f'got {_short(list(value))}') from None
    if param.kind == 'topic':
        value = _scalar(param, 'str', value)
        try:
            if topic_check is not None:
                topic_check(value)
        except Exception:   # rclpy raises its own InvalidTopicNameException family
            raise ParamError(f'{param.name}: allowed {param.allowed()} (letters, digits, '
                             f'_ and /, not starting with a digit), got {_short(value)}') from None
        return value
    return _scalar(param, param.kind, value)


def descriptor(param: Param) -> ParameterDescriptor:
    d = ParameterDescriptor(description=param.description, read_only=not param.dynamic,
                            additional_constraints=f'allowed {param.allowed()}')
    if param.range is not None and param.kind == 'float':
        d.floating_point_range = [FloatingPointRange(from_value=float(param.range[0]),
                                                     to_value=float(param.range[1]))]
    elif param.range is not None and param.kind == 'int':
        d.integer_range = [IntegerRange(from_value=int(param.range[0]),
                                        to_value=int(param.range[1]), step=1)]
    # an empty list has no ROS type of its own: let the user's list give it one
    d.dynamic_typing = param.kind.endswith('_list') and not param.default
    return d


def resolvable_topic(topic: str) -> None:
    """A topic name check without a node: the name made absolute as a node resolves it
    (``~/`` and a relative name under ``/``); raises rclpy's exception."""
    from rclpy.validate_full_topic_name import validate_full_topic_name
    validate_full_topic_name('/' + topic.removeprefix('~').lstrip('/'))


def unknown_error(name: str, known: Sequence[str], owner: str,
                  listed_by: str = '--help') -> ParamError:
    """``name`` is not in ``known`` (the parameters of ``owner``, which ``listed_by``
    lists): one line, with the closest known name as a hint."""
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    hint = f' (did you mean {close[0]}?)' if close else ''
    shown = name if len(name) <= 80 else name[:80] + f'... ({len(name)} characters)'
    return ParamError(f'{shown}: unknown parameter of {owner}{hint}; allowed: the names '
                      f'listed by {listed_by}')


def given_names(node: Node) -> list[str]:
    """Every parameter name the user gave this node (declared from the overrides)."""
    names = node.list_parameters([], 0).names
    return [n for n in names if n not in _RCLPY_OWN and not n.startswith(_RCLPY_PREFIXES)]


def check_values(table: Sequence[Param], given: Mapping[str, Any], owner: str,
                 topic_check: Callable[[str], None] | None = None) -> dict[str, Any]:
    """name -> checked value of every parameter of ``table``, ``given`` over the defaults;
    ParamError (one line) on a name the table does not have or a bad value."""
    by_name = {p.name: p for p in table}
    for name in given:
        if name not in by_name:
            raise unknown_error(name, sorted(by_name), owner)
    values = {}
    for param in table:
        value = given.get(param.name, param.default)
        values[param.name] = value if value == [] else check(param, value, topic_check)
    return values


def declare(node: Node, table: Sequence[Param],
            topic_check: Callable[[str], None] | None = None,
            owner: str | None = None) -> dict[str, Any]:
    """Declare every parameter of ``table`` on ``node``; returns name -> checked value.

    Raises ParamError (one line) on a name the table does not have or a bad value
    (``owner``: how that line names the node, default its name)."""
    given = {name: node.get_parameter(name).value for name in given_names(node)}
    values = check_values(table, given, owner or node.get_name(), topic_check)
    for param in table:
        if param.name in given:
            node.undeclare_parameter(param.name)
        node.declare_parameter(param.name, values[param.name], descriptor(param),
                               ignore_override=True)
    by_name = {p.name: p for p in table}
    node.add_on_set_parameters_callback(
        lambda params: _on_set(by_name, params, topic_check))
    return values


def _on_set(by_name: Mapping[str, Param], params, topic_check) -> SetParametersResult:
    for p in params:
        param = by_name.get(p.name)
        if param is None:
            continue
        try:
            check(param, p.value, topic_check)
        except ParamError as err:
            return SetParametersResult(successful=False, reason=str(err))
    return SetParametersResult(successful=True)


def help_table(table: Sequence[Param]) -> str:
    """The parameters as text for ``--help``: name, default, what is allowed, description."""
    lines = []
    for p in table:
        flag = ' (settable at run time)' if p.dynamic else ''
        lines.append(f'  {p.name} = {p.default!r}: {p.description}; {p.allowed()}{flag}')
    return '\n'.join(lines)


def gripper_table() -> list[Param]:
    """``gripper.*``: the design, declared by every node with the values of
    config/gripper.yaml (their one definition) as defaults, so an override reaches
    the model of whichever node it is given to."""
    from logspiral_ros.model.design import (
        check_yaml_value, load_values, params_from_dict, yaml_range)
    values = load_values()
    params_from_dict(values)            # the shipped file itself must be a valid design
    return [Param(f'gripper.{key}', value,
                  f'gripper design (config/gripper.yaml), {yaml_range(key)}',
                  rule=functools.partial(check_yaml_value, key))
            for key, value in values.items()]


def design_from(values: Mapping[str, Any]):
    """The :class:`~logspiral_ros.model.design.Design` of the declared ``gripper.*``."""
    from logspiral_ros.model.design import DesignError, derive, params_from_dict
    try:
        return derive(params_from_dict({k[len('gripper.'):]: v for k, v in values.items()
                                        if k.startswith('gripper.')}))
    except DesignError as err:
        raise ParamError(str(err)) from None
