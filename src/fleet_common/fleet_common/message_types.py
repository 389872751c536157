"""Message types by name: the rclpy class of a type name, and the rosbags type store of
the fleet's bags (ROS 2 Jazzy's types and the fleet's own, ``fleet_msgs/msg/ControllerState``
and ``ControllerStateBatch``, read from their installed definitions, the ones ``make setup``
generated the Python messages from)."""
from __future__ import annotations

import importlib
import os
import sys
from functools import lru_cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

OWN_TYPES = ('fleet_msgs/msg/ControllerState', 'fleet_msgs/msg/ControllerStateBatch')


class UnknownMessageType(ValueError):
    """A type name that names no installed message."""


def message_class(type_name: str):
    """The rclpy class of ``package/msg/Name`` (or ``package/srv/Name``)."""
    try:
        package, kind, name = type_name.split('/')
        return getattr(importlib.import_module(f'{package}.{kind}'), name)
    except (ValueError, ImportError, AttributeError):
        raise UnknownMessageType(f'unknown message type {type_name!r}') from None


def message_definition(package: str, message: str) -> Path:
    """The installed ``.msg`` file of ``package/msg/message``: in an ament prefix, or the
    venv's (where ``make setup`` installs the fleet's messages)."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p] + [sys.prefix]
    for prefix in prefixes:
        path = Path(prefix, 'share', package, 'msg', f'{message}.msg')
        if path.exists():
            return path
    raise UnknownMessageType(f'{package}/msg/{message}: no definition in {", ".join(prefixes)} '
                             f'(make setup builds it)')


@lru_cache(maxsize=1)
def fleet_typestore():
    """Jazzy's type store with ``OWN_TYPES`` registered (one per process)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name in OWN_TYPES:
        package, _, message = name.split('/')
        types.update(get_types_from_msg(message_definition(package, message).read_text(), name))
    store.register(types)
    return store
