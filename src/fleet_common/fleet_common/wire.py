"""Pre-serialized messages: the CDR bytes of a message whose strings never change, with
only its stamp and numbers rewritten for each send, and read back the same way.

Profiling the lockstep fleet (docs/performance.md) showed that building a message in
Python and converting it for the serializer cost more CPU than sending it. A
:class:`WireLayout` is calibrated once with rclpy's own serializer: the template message
is serialized with a distinct sentinel in every numeric field that changes, and the
sentinels' byte offsets are where later values go. Nothing about CDR is assumed beyond
what that calibration finds. rclpy's ``serialize_message`` returns its size estimate,
which for some types runs past the end of the CDR (JointState with empty sequences: by 8
bytes, which rosbags then refuses to read from a bag), so the template is re-serialized
exactly with rosbags, the bag library, and checked against rclpy's reading (tests).

Receiving is the mirror image: :meth:`WireLayout.decode` reads the stamp and numbers of
a message whose every other byte (strings, sizes, zero covariances) equals the
template's, which is what the fleet's own nodes send; anything else is left to rclpy's
deserializer, so a message from another source is still read and checked in full.
"""
from __future__ import annotations

import hashlib
import importlib.metadata
import os
import struct
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable, NamedTuple, Sequence

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.serde import SerdeError

from .message_types import fleet_typestore
from .messages import (
    CONTROLLER_STATE_VALUES,
    controller_state_message,
    controller_state_values,
    odometry_fields,
    odometry_message,
    pose_message,
    pose_message_numbers,
    rotor_speeds_message,
    stamp_ns_of,
    transforms_message,
    wrench_input,
    wrench_message,
)
from .state_odometry import OdometryFields, odometry_values, state_from_odometry_numbers
from .timing import NS_PER_S, split_stamp

_SEC_SENTINEL = 0x5A3C1E27
_NANOSEC_SENTINEL = 0x2B4D6F18


def raw_stamp_ns(raw: bytes | memoryview, offset: int = 4, at: int = 0) -> int:
    """The header stamp (or a Clock's time, at the same place) in ns of a serialized
    message: 4-byte CDR encapsulation, then int32 sec and uint32 nanosec (``offset``: where
    the stamp is in a message that does not start with it; ``at``: where the message starts
    in ``raw``)."""
    sec, nanosec = struct.unpack_from('<iI' if raw[at + 1] == 1 else '>iI', raw, at + offset)
    return sec * NS_PER_S + nanosec


def _sentinels(count: int) -> np.ndarray:
    # distinct doubles whose bytes cannot occur in short strings, lengths or zeros
    return -1.234567890123e-123 * (1.0 + np.arange(count) * 1.000000001e-3)


def _exact_cdr(data: bytes, msg_type) -> bytes:
    """``data`` without the slack past its CDR end, padding zeroed."""
    package = msg_type.__module__.split('.')[0]
    typename = f'{package}/msg/{msg_type.__name__}'
    store = fleet_typestore()
    for end in range(len(data), max(len(data) - 16, 4), -1):
        try:
            message = store.deserialize_cdr(data[:end], typename)
        except SerdeError:
            continue
        return bytes(store.serialize_cdr(message, typename))
    raise ValueError(f'{typename}: rclpy\'s serialization could not be read back')


# exact template bytes by message content: building the rosbags type store and its
# serializers costs a node process about 0.2 s of CPU at start-up, for the same few
# templates every time
TEMPLATE_CACHE = Path(__file__).with_name('__pycache__') / 'wire_templates'
ROSBAGS_VERSION = importlib.metadata.version('rosbags')


def exact_template_bytes(template) -> bytes:
    """The exact CDR bytes of ``template`` (``_exact_cdr`` of rclpy's serialization),
    cached on disk by the message's type and every field value (its full repr)."""
    with np.printoptions(threshold=sys.maxsize):  # no '...' in the repr of a long array
        text = f'{type(template).__module__}.{type(template).__name__}\n{ROSBAGS_VERSION}\n{template!r}'
    path = TEMPLATE_CACHE / f'{hashlib.sha256(text.encode()).hexdigest()}.cdr'
    try:
        return path.read_bytes()
    except OSError:
        pass
    data = _exact_cdr(serialize_message(template), type(template))
    try:  # a cache that cannot be written only costs the next process the same time
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, delete=False) as handle:
            handle.write(data)
        os.replace(handle.name, path)
    except OSError:
        pass
    return data


def _step(msg, part: str):
    """``msg.part``, where a part may index a sequence: ``markers[3]``."""
    name, _, index = part.partition('[')
    value = getattr(msg, name)
    return value[int(index[:-1])] if index else value


def _resolve(msg, path: str):
    *parents, name = path.split('.')
    for part in parents:
        msg = _step(msg, part)
    return msg, name


class WireLayout:
    """Byte offsets of the ``stamps`` (paths of Time fields, by default ``header.stamp``;
    each gets the same stamp) and of the float64 ``fields`` (attribute paths, e.g.
    ``pose.position.x`` or ``markers[2].points[5].y``; a sequence field keeps the
    template's length) in the serialized ``template``, a message built for the purpose:
    calibration overwrites those fields."""

    def __init__(self, template, fields: Sequence[str], stamps: Sequence[str] = ('header.stamp',)) -> None:
        self.msg_type = type(template)
        sizes = []
        for path in fields:
            owner, name = _resolve(template, path)
            value = getattr(owner, name)
            sizes.append(1 if isinstance(value, float) else len(value))
        sentinels = _sentinels(sum(sizes))
        start = 0
        for path, size in zip(fields, sizes):
            owner, name = _resolve(template, path)
            chunk = sentinels[start:start + size]
            setattr(owner, name, float(chunk[0]) if size == 1 and isinstance(getattr(owner, name), float)
                    else chunk.tolist())
            start += size
        for path in stamps:
            owner, name = _resolve(template, path)
            getattr(owner, name).sec = _SEC_SENTINEL
            getattr(owner, name).nanosec = _NANOSEC_SENTINEL
        data = exact_template_bytes(template)
        self.size = len(data)
        value_offsets = [self._find(data, np.float64(value).tobytes(), f'{self.msg_type.__name__} value {i}')
                         for i, value in enumerate(sentinels)]
        sec_offsets = self._find_all(data, np.int32(_SEC_SENTINEL).tobytes(), len(stamps), 'stamp.sec')
        nanosec_offsets = self._find_all(data, np.uint32(_NANOSEC_SENTINEL).tobytes(), len(stamps), 'stamp.nanosec')
        self.count = len(value_offsets)
        self._values = (np.array(value_offsets, dtype=np.intp).reshape(-1, 1) + np.arange(8)).ravel()
        # (sec, nanosec) byte runs of every stamp, in the order encode() writes them
        stamp_offsets = np.ravel(np.column_stack([sec_offsets, nanosec_offsets]))
        self._stamp = (stamp_offsets[:, None] + np.arange(4)).ravel()
        self._stamp_count = len(stamps)
        self._template = np.frombuffer(data, dtype=np.uint8).copy()
        self._template[self._values] = 0
        self._template[self._stamp] = 0
        self._sec_offset, self._nanosec_offset = sec_offsets[0], nanosec_offsets[0]
        # the bytes a decoded message must share with the template, as contiguous runs
        fixed = np.ones(self.size, dtype=bool)
        fixed[self._values] = False
        fixed[self._stamp] = False
        edges = np.flatnonzero(np.diff(np.concatenate(([0], fixed.astype(np.int8), [0]))))
        self._fixed_runs = tuple(zip(edges[0::2].tolist(), edges[1::2].tolist()))
        self._template_bytes = self._template.tobytes()

    @staticmethod
    def _find(data: bytes, pattern: bytes, what: str) -> int:
        offset = data.find(pattern)
        if offset < 0 or data.find(pattern, offset + 1) >= 0:
            raise ValueError(f'{what}: not found exactly once in the serialized template')
        return offset

    @staticmethod
    def _find_all(data: bytes, pattern: bytes, count: int, what: str) -> list[int]:
        offsets, offset = [], data.find(pattern)
        while offset >= 0:
            offsets.append(offset)
            offset = data.find(pattern, offset + 1)
        if len(offsets) != count:
            raise ValueError(f'{what}: found {len(offsets)} times in the serialized template, expected {count}')
        return offsets

    def encode(self, stamp_ns: int, values) -> bytes:
        """The serialized message with this stamp and these values (in ``fields`` order)."""
        buffer = self._template.copy()
        sec, nanosec = split_stamp(stamp_ns)
        buffer[self._stamp] = np.array([sec & 0xFFFFFFFF, nanosec] * self._stamp_count,
                                       dtype=np.uint32).view(np.uint8)
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (self.count,):
            raise ValueError(f'{self.msg_type.__name__}: expected {self.count} values, got shape {values.shape}')
        buffer[self._values] = values.view(np.uint8)
        return buffer.tobytes()

    def decode(self, data: bytes) -> tuple[int, np.ndarray] | None:
        """(stamp_ns, values in ``fields`` order) of ``data``, or None unless every byte
        outside the stamp and values equals the template's (then deserialize it in full)."""
        if len(data) != self.size:
            return None
        template = self._template_bytes
        for start, end in self._fixed_runs:
            if data[start:end] != template[start:end]:
                return None
        buffer = np.frombuffer(data, dtype=np.uint8)
        sec = int(buffer[self._sec_offset:self._sec_offset + 4].view(np.int32)[0])
        nanosec = int(buffer[self._nanosec_offset:self._nanosec_offset + 4].view(np.uint32)[0])
        return sec * NS_PER_S + nanosec, buffer[self._values].view(np.float64)


ODOMETRY_FIELDS = tuple(f'pose.pose.position.{a}' for a in 'xyz') + tuple(
    f'pose.pose.orientation.{a}' for a in 'xyzw') + tuple(f'twist.twist.linear.{a}' for a in 'xyz') + tuple(
    f'twist.twist.angular.{a}' for a in 'xyz')
POSE_FIELDS = tuple(f'pose.position.{a}' for a in 'xyz') + tuple(f'pose.orientation.{a}' for a in 'xyzw')
WRENCH_FIELDS = ('wrench.force.z', 'wrench.torque.x', 'wrench.torque.y', 'wrench.torque.z')


def odometry_layout(child_frame: str) -> WireLayout:
    """``<ns>/odom`` of one vehicle: the 13 numbers of :class:`OdometryFields`, in order."""
    zero = OdometryFields((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    return WireLayout(odometry_message(zero, 0, child_frame), ODOMETRY_FIELDS)


def pose_layout() -> WireLayout:
    """``<ns>/reference_pose`` in the world frame: ``messages.pose_numbers``, in order."""
    return WireLayout(pose_message([0.0] * 4, 0), POSE_FIELDS)


def wrench_layout(frame: str) -> WireLayout:
    """``<ns>/cmd_wrench``: (u1, u2, u3, u4), force.x and force.y zero."""
    return WireLayout(wrench_message([0.0] * 4, 0, frame), WRENCH_FIELDS)


def transforms_layout(child_frames: Sequence[str]) -> WireLayout:
    """``/tf`` of world -> each of ``child_frames``: 7 numbers per frame (translation x, y, z,
    rotation x, y, z, w), in order; one stamp for all."""
    fields = [f'transforms[{i}].transform.{part}.{axis}' for i in range(len(child_frames))
              for part, axes in (('translation', 'xyz'), ('rotation', 'xyzw')) for axis in axes]
    stamps = [f'transforms[{i}].header.stamp' for i in range(len(child_frames))]
    identity = [(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)] * len(child_frames)
    return WireLayout(transforms_message(child_frames, identity, 0), fields, stamps)


def rotor_speeds_layout(frame: str) -> WireLayout:
    """``<ns>/rotor_speeds``: the four rotor speeds [rad/s], in rotor order."""
    return WireLayout(rotor_speeds_message([0.0] * 4, 0, frame), ('velocity',))


def controller_state_layout(frame: str) -> WireLayout:
    """``<ns>/controller_state``: the numbers of ``messages.CONTROLLER_STATE_VALUES``."""
    return WireLayout(controller_state_message([0.0] * len(CONTROLLER_STATE_VALUES), 0, frame),
                      CONTROLLER_STATE_VALUES)


def controller_state_batch_layout(frame: str, rows: int, columns: int) -> WireLayout:
    """``<ns>/controller_state_batch`` of ``rows`` ticks (fleet_msgs/ControllerStateBatch):
    the rows' ``columns`` values, row by row, then when each row was answered."""
    from fleet_msgs.msg import ControllerStateBatch
    template = ControllerStateBatch(columns=columns, values=[0.0] * (rows * columns), answered_at=[0.0] * rows)
    template.header.frame_id = frame
    return WireLayout(template, ('values', 'answered_at'))


class Received(NamedTuple):
    stamp_ns: int
    values: np.ndarray  # in the layout's ``fields`` order
    message: Any  # the deserialized message when it did not match the layout, else None


class WireReader:
    """Reads the raw bytes of one topic: the fleet's own messages (laid out as ``layout``)
    at their offsets, any other through rclpy's deserializer and ``values_of``; the caller
    checks strings (frames, names) only when ``Received.message`` is not None."""

    def __init__(self, layout: WireLayout, values_of: Callable[[Any], Sequence[float]]) -> None:
        self.layout = layout
        self.values_of = values_of

    def read(self, data: bytes) -> Received:
        decoded = self.layout.decode(data)
        if decoded is not None:
            return Received(decoded[0], decoded[1], None)
        msg = deserialize_message(data, self.layout.msg_type)
        return Received(stamp_ns_of(msg.header.stamp), np.asarray(self.values_of(msg), dtype=float), msg)


def odometry_reader(child_frame: str) -> WireReader:
    """Raw ``<ns>/odom``: values are the 13 numbers of ``state_odometry.ODOMETRY_FIELD_NAMES``."""
    return WireReader(odometry_layout(child_frame), lambda msg: odometry_values(odometry_fields(msg)))


class WrongFrame(ValueError):
    """A message in frames other than the ones its topic carries."""


def odometry_state(odometry: Received, child_frame: str) -> np.ndarray:
    """The state an odometry read by :func:`odometry_reader` measures. Raises
    :class:`WrongFrame` unless it is world -> ``child_frame``, and
    ``state_odometry.InvalidMeasurement`` for numbers that are no state (non-finite, say)."""
    msg = odometry.message
    if msg is not None and (msg.header.frame_id != 'world' or msg.child_frame_id != child_frame):
        raise WrongFrame(f'odometry in frames {msg.header.frame_id!r} -> {msg.child_frame_id!r}, '
                         f'expected world -> {child_frame!r}')
    return state_from_odometry_numbers(odometry.values)


def pose_reader() -> WireReader:
    """Raw ``<ns>/reference_pose``: values are ``messages.pose_numbers``; the caller checks
    the frame of a message read in full."""
    return WireReader(pose_layout(), pose_message_numbers)


def wrench_reader(frame: str) -> WireReader:
    """Raw ``<ns>/cmd_wrench``: values are (u1, u2, u3, u4)."""
    return WireReader(wrench_layout(frame), wrench_input)


def controller_state_reader(frame: str) -> WireReader:
    """Raw ``<ns>/controller_state``: values in ``messages.CONTROLLER_STATE_VALUES`` order."""
    return WireReader(controller_state_layout(frame), controller_state_values)
