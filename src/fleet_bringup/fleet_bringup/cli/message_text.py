"""Messages as text for the ``fleet`` verbs: a message from YAML (``fill_message``, with
``ros2 topic pub``'s ``now`` and ``auto``), a message as YAML or CSV, and the ros2cli QoS
flags of ``echo`` and ``pub``."""
from __future__ import annotations

from typing import Any

from fleet_common import message_types


class TopicError(RuntimeError):
    pass


def message_class(type_name: str):
    try:
        return message_types.message_class(type_name)
    except message_types.UnknownMessageType as error:
        raise TopicError(str(error)) from None


def message_to_dict(msg) -> Any:
    """Plain Python structure of a ROS message (fields in declaration order)."""
    if hasattr(msg, 'get_fields_and_field_types'):
        return {name: message_to_dict(getattr(msg, name)) for name in msg.get_fields_and_field_types()}
    if hasattr(msg, 'tolist'):
        return msg.tolist()
    if isinstance(msg, (list, tuple)):
        return [message_to_dict(v) for v in msg]
    if isinstance(msg, bytes):
        return list(msg)
    return msg


def flatten(value: Any) -> list[str]:
    if isinstance(value, dict):
        return [item for v in value.values() for item in flatten(v)]
    if isinstance(value, list):
        return [item for v in value for item in flatten(v)]
    return [str(value)]


def select_field(msg, path: str | None):
    if not path:
        return msg
    for part in path.split('.'):
        if not hasattr(msg, part):
            raise TopicError(f'--field: message has no field {part!r} (in {path!r})')
        msg = getattr(msg, part)
    return msg


def fill_message(msg, data: Any, where: str = '', now=None):
    """Set the fields of ``msg`` from a mapping (nested messages as nested mappings);
    an unknown field is refused by name. As in ``ros2 topic pub``, with ``now`` (a
    builtin_interfaces/Time factory) a Time field given as ``now`` is the time now and a
    Header given as ``auto`` has that stamp and an empty frame."""
    if not isinstance(data, dict):
        raise TopicError(f'{where or "message"}: expected a mapping of fields, got {data!r}')
    fields = msg.get_fields_and_field_types()
    for name, value in data.items():
        if name not in fields:
            raise TopicError(f'{where}{name}: no such field (fields: {", ".join(fields)})')
        current = getattr(msg, name)
        kind = fields[name]
        if now is not None and (kind, value) in (('builtin_interfaces/Time', 'now'), ('std_msgs/Header', 'auto')):
            setattr(current, 'stamp', now()) if kind == 'std_msgs/Header' else setattr(msg, name, now())
        elif hasattr(current, 'get_fields_and_field_types'):
            fill_message(current, value, f'{where}{name}.', now)
        else:
            try:
                setattr(msg, name, float(value) if isinstance(current, float) and isinstance(value, int) else value)
            except (TypeError, ValueError, AssertionError) as error:
                raise TopicError(f'{where}{name}: cannot take {value!r}: {error}') from None
    return msg


QOS_POLICIES = {'reliability': ('system_default', 'reliable', 'best_effort'),
                'durability': ('system_default', 'transient_local', 'volatile'),
                'history': ('system_default', 'keep_last', 'keep_all')}


def qos_from_args(args, default):
    """``default`` (or ``--qos-profile``) with ``--qos-depth``, ``--qos-history``,
    ``--qos-reliability``, ``--qos-durability`` applied, as ros2 topic echo / pub take them."""
    import copy

    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSPresetProfiles, ReliabilityPolicy
    profile = copy.copy(QoSPresetProfiles.get_from_short_key(args.qos_profile) if args.qos_profile else default)
    policies = {'reliability': ReliabilityPolicy, 'durability': DurabilityPolicy, 'history': HistoryPolicy}
    for name, policy in policies.items():
        chosen = getattr(args, f'qos_{name}')
        if chosen is not None:
            setattr(profile, name, policy[chosen.upper()])
    if args.qos_depth is not None:
        profile.depth = args.qos_depth
    return profile


QOS_PROFILES = ('system_default', 'sensor_data', 'services_default', 'parameters', 'parameter_events',
                'action_status_default', 'best_available')  # rclpy.qos.QoSPresetProfiles' short keys


def add_qos_arguments(parser) -> None:
    parser.add_argument('--qos-profile', choices=QOS_PROFILES,
                        help='a QoS preset to start from (default: echo matches the publishers, pub is reliable)')
    parser.add_argument('--qos-depth', type=int, help='queue depth')
    for name, choices in QOS_POLICIES.items():
        parser.add_argument(f'--qos-{name}', choices=choices, help=f'{name} policy')
