"""A subscription that tells its callback which writer (DDS endpoint GID) sent each message.

rclpy (Jazzy, 7.1) hands a subscription callback a ``MessageInfo`` with the timestamps and the
sequence numbers but without the publisher GID, although rcl's ``rmw_message_info_t`` holds it.
:class:`GidSubscription` is a :class:`rclpy.waitable.Waitable` that owns an rcl subscription
and takes each message itself with ``rcl_take_serialized_message`` (through ``ctypes``), which
fills the whole ``rmw_message_info_t``; the bytes are then deserialized by rclpy
(``raw=True`` passes them on as they are). Both of rclpy's executors serve it: the
SingleThreadedExecutor through the wait set, the EventsExecutor through its waitable support.

The GID is the 16 bytes of ``rmw_gid_t.data`` (``RMW_GID_STORAGE_SIZE`` in Jazzy), the same
bytes the ROS graph gives as ``TopicEndpointInfo.endpoint_gid``: a message's writer is looked
up in ``Node.get_publishers_info_by_topic`` by it. The layout of the C structures is that of
rmw Jazzy; the first take compares the GID's implementation identifier with the running
RMW's, so a different layout raises at once instead of being misread.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os
import sys
from collections.abc import Callable

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from rclpy.type_support import check_is_valid_msg_type
from rclpy.utilities import get_rmw_implementation_identifier
from rclpy.waitable import NumberOfEntities, Waitable

#: bytes of an endpoint GID (rmw Jazzy: RMW_GID_STORAGE_SIZE)
GID_SIZE = 16
#: rcl's "nothing to take"
_RCL_RET_SUBSCRIPTION_TAKE_FAILED = 401
_RCL_RET_OK = 0
#: first capacity (bytes) of a subscription's take buffer; rmw grows it as needed
_BUFFER_BYTES = 512


class _Allocator(ctypes.Structure):
    _fields_ = [('allocate', ctypes.c_void_p), ('deallocate', ctypes.c_void_p),
                ('reallocate', ctypes.c_void_p), ('zero_allocate', ctypes.c_void_p),
                ('state', ctypes.c_void_p)]


class _Uint8Array(ctypes.Structure):      # rcutils_uint8_array_t = rcl_serialized_message_t
    _fields_ = [('buffer', ctypes.POINTER(ctypes.c_uint8)), ('buffer_length', ctypes.c_size_t),
                ('buffer_capacity', ctypes.c_size_t), ('allocator', _Allocator)]


class _Gid(ctypes.Structure):             # rmw_gid_t
    _fields_ = [('implementation_identifier', ctypes.c_char_p),
                ('data', ctypes.c_uint8 * GID_SIZE)]


class _MessageInfo(ctypes.Structure):     # rmw_message_info_t
    _fields_ = [('source_timestamp', ctypes.c_int64), ('received_timestamp', ctypes.c_int64),
                ('publication_sequence_number', ctypes.c_uint64),
                ('reception_sequence_number', ctypes.c_uint64),
                ('publisher_gid', _Gid), ('from_intra_process', ctypes.c_bool)]


def _library(name: str) -> ctypes.CDLL:
    """``lib<name>.so`` as rclpy loaded it (the venv's lib/ for the PyPI wheels, the ROS
    install's lib/ on LD_LIBRARY_PATH otherwise)."""
    for path in (f'lib{name}.so', os.path.join(sys.prefix, 'lib', f'lib{name}.so'),
                 ctypes.util.find_library(name)):
        if not path:
            continue
        try:
            return ctypes.CDLL(path)
        except OSError:
            continue
    raise OSError(f'lib{name}.so not found (the library rclpy runs on)')


class _Rcl:
    """The C functions used, loaded once."""

    def __init__(self) -> None:
        rcl, rcutils = _library('rcl'), _library('rcutils')
        rcutils.rcutils_get_default_allocator.restype = _Allocator
        rcutils.rcutils_uint8_array_init.argtypes = [
            ctypes.POINTER(_Uint8Array), ctypes.c_size_t, ctypes.POINTER(_Allocator)]
        rcutils.rcutils_uint8_array_init.restype = ctypes.c_int
        rcutils.rcutils_uint8_array_fini.argtypes = [ctypes.POINTER(_Uint8Array)]
        rcutils.rcutils_uint8_array_fini.restype = ctypes.c_int
        rcl.rcl_take_serialized_message.argtypes = [
            ctypes.c_void_p, ctypes.POINTER(_Uint8Array), ctypes.POINTER(_MessageInfo),
            ctypes.c_void_p]
        rcl.rcl_take_serialized_message.restype = ctypes.c_int
        self.take = rcl.rcl_take_serialized_message
        self.init_array = rcutils.rcutils_uint8_array_init
        self.fini_array = rcutils.rcutils_uint8_array_fini
        self.allocator = rcutils.rcutils_get_default_allocator
        self.rmw_identifier = get_rmw_implementation_identifier().encode()


@functools.cache
def _rcl() -> _Rcl:
    return _Rcl()


def gid_hex(gid: bytes | list[int]) -> str:
    """An endpoint GID as the dotted hex ``TopicEndpointInfo`` prints (first 16 bytes)."""
    return '.'.join(f'{b:02x}' for b in bytes(gid)[:GID_SIZE])


class GidSubscription(Waitable):
    """A subscription of ``msg_type`` on ``topic`` whose ``callback(msg, gid)`` gets the
    writer's endpoint GID (bytes) with each message (``raw``: the serialized bytes as
    ``msg``). ``admit(gid, data)``, if given, is asked first with the serialized bytes: a
    message it refuses is dropped without being deserialized (a flood costs a take and a
    look-up per message). Made by :func:`create_gid_subscription`; :meth:`destroy` removes
    it."""

    def __init__(self, node: Node, msg_type, topic: str,
                 callback: Callable[[object, bytes], None], qos: QoSProfile,
                 raw: bool = False,
                 admit: Callable[[bytes, bytes], bool] | None = None) -> None:
        super().__init__(node.default_callback_group)
        check_is_valid_msg_type(msg_type)
        self._rcl = _rcl()
        self._node = node
        with node.handle:
            self.handle = _rclpy.Subscription(node.handle, msg_type, topic,
                                              qos.get_c_qos_profile())
        self.msg_type, self.raw, self.callback, self.qos_profile = msg_type, raw, callback, qos
        self.admit = admit
        self.topic_name = self.handle.get_topic_name()
        self._buffer = _Uint8Array()
        allocator = self._rcl.allocator()
        if self._rcl.init_array(ctypes.byref(self._buffer), _BUFFER_BYTES,
                                ctypes.byref(allocator)) != _RCL_RET_OK:
            raise MemoryError(f'{self.topic_name}: cannot allocate the take buffer')
        self._info = _MessageInfo()
        self._index: int | None = None
        self._destroyed = False
        self._checked = False          # the message info's layout, at the first message
        self._args = (self.handle.pointer, ctypes.byref(self._buffer), ctypes.byref(self._info),
                      None)

    # ---------------------------------------------------------------- Waitable
    def add_to_wait_set(self, wait_set) -> None:
        self._index = wait_set.add_subscription(self.handle)

    def is_ready(self, wait_set) -> bool:
        return self._index is not None and wait_set.is_ready('subscription', self._index)

    def get_num_entities(self) -> NumberOfEntities:
        return NumberOfEntities(num_subs=1)

    def take_data(self) -> list[tuple[object, bytes]]:
        """Every admitted message waiting, deserialized. All at once: taken one per call,
        the EventsExecutor's per-event work made a message cost some 90 us more than a plain
        subscription's, against some 30 us this way (the last take finds nothing)."""
        taken = []
        admit = self.admit
        while (one := self.take()) is not None:
            data, gid = one
            if admit is None or admit(gid, data):
                taken.append((self.message(data), gid))
        return taken

    def message(self, data: bytes):
        """The message of serialized ``data`` (the bytes themselves with ``raw``)."""
        return data if self.raw else deserialize_message(data, self.msg_type)

    async def execute(self, taken: list[tuple[object, bytes]]) -> None:
        for msg, gid in taken or ():
            self.callback(msg, gid)

    # ---------------------------------------------------------------- the take
    def take(self) -> tuple[bytes, bytes] | None:
        """One message's serialized bytes and its writer's GID, or None if none is
        waiting."""
        # the executors call this from the node's thread, where destroy() also runs: the
        # handle is alive unless destroyed, which the flag says (no per-take handle lock)
        if self._destroyed:
            return None
        ret = self._rcl.take(*self._args)
        if ret == _RCL_RET_SUBSCRIPTION_TAKE_FAILED:
            return None
        if ret != _RCL_RET_OK:
            raise RuntimeError(f'{self.topic_name}: rcl_take_serialized_message returned {ret}')
        info = self._info
        if not self._checked:
            if info.publisher_gid.implementation_identifier != self._rcl.rmw_identifier:
                raise RuntimeError(
                    f'{self.topic_name}: the message info does not have the rmw Jazzy layout '
                    f'(implementation {info.publisher_gid.implementation_identifier!r}, '
                    f'expected {self._rcl.rmw_identifier!r}): the writer of a message cannot '
                    'be read')
            self._checked = True
        data = ctypes.string_at(self._buffer.buffer, self._buffer.buffer_length)
        return data, bytes(info.publisher_gid.data)

    # ---------------------------------------------------------------- like a Subscription
    def get_publisher_count(self) -> int:
        """Publishers matched with this subscription."""
        return self.handle.get_publisher_count()

    def destroy(self) -> None:
        """Remove it from its node and free the rcl subscription."""
        self._destroyed = True
        try:
            self._node.remove_waitable(self)
        except (ValueError, KeyError):
            pass
        self.handle.destroy_when_not_in_use()
        if self._buffer.buffer:
            self._rcl.fini_array(ctypes.byref(self._buffer))


def create_gid_subscription(node: Node, msg_type, topic: str,
                            callback: Callable[[object, bytes], None], qos: QoSProfile,
                            raw: bool = False,
                            admit: Callable[[bytes, bytes], bool] | None = None
                            ) -> GidSubscription:
    """A :class:`GidSubscription` added to ``node`` (served by whatever executor spins it)."""
    sub = GidSubscription(node, msg_type, topic, callback, qos, raw, admit)
    node.add_waitable(sub)
    return sub
