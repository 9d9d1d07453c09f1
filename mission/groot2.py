"""Live monitoring in Groot2: a server speaking BehaviorTree.CPP's Groot2 protocol.

Wire format (BehaviorTree.CPP v4, ``include/behaviortree_cpp/loggers/groot2_protocol.h``
and ``src/loggers/groot2_publisher.cpp``): ZeroMQ request/reply, multipart messages. A
request's first part is 6 bytes ``protocol u8 (2) | type u8 | request id u32 LE``; the
reply's first part repeats them and adds the server's 16-byte tree UUID, the payload is the
second part; a failed request is answered ``["error", message]``. Request types:

- ``T`` full tree: BT.CPP's ``WriteTreeToXML(tree, add_metadata=true)`` view, every node
  with its ``_uid`` (:func:`behaviors.btcpp.monitor_tree`);
- ``S`` status: 3 bytes per node, ``uid u16 LE | status u8`` (IDLE 0, RUNNING 1, SUCCESS 2,
  FAILURE 3; 10 + the previous status when a finished node was reset to idle);
- ``B`` blackboard (``"name;name"`` -> msgpack of ``{name: {key: value}}``): the mission's
  public state (phase, homing mode, ...) under the main tree's name;
- ``r`` / ``t`` recording: start/stop, then the transitions since the last request, 9 bytes
  each (``microseconds u48 LE | uid u16 | status u8``, mission time since the start);
- hooks (``I R U D A X``: Groot2's breakpoints) are answered but never installed: the tree is
  ticked by the executive alone, and an observer never calls back into it.

Every request refreshes the heartbeat (:attr:`Groot2Server.connected`). The PUB socket on
``port + 1`` is bound as BT.CPP does (Groot2 connects to both) and stays silent.

Fed by the executive's telemetry (DESIGN.md "Telemetry"): :class:`Groot2Observer` turns each
tick's snapshot into a status buffer in the executive's thread; the server thread only
copies that buffer under a lock, it never reads the tree.
"""

from __future__ import annotations

import logging
import secrets
import struct
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import msgpack
import zmq

from behaviors.btcpp import MonitorTree, monitor_tree
from behaviors.loader import NodeSpec
from perception.errors import InputError

log = logging.getLogger(__name__)

DEFAULT_PORT = 1667
PROTOCOL_ID = 2
REQUEST_HEADER = struct.Struct("<BBI")  # protocol, type, request id
REPLY_HEADER_SIZE = REQUEST_HEADER.size + 16

FULLTREE, STATUS, BLACKBOARD = b"T", b"S", b"B"
HOOK_INSERT, HOOK_REMOVE, BREAKPOINT_REACHED, BREAKPOINT_UNLOCK = b"I", b"R", b"N", b"U"
HOOKS_DUMP, REMOVE_ALL_HOOKS, DISABLE_ALL_HOOKS = b"D", b"A", b"X"
TOGGLE_RECORDING, GET_TRANSITIONS = b"r", b"t"

IDLE, RUNNING, SUCCESS, FAILURE = 0, 1, 2, 3
#: py_trees status value -> BT.CPP NodeStatus
BTCPP_STATUS = {"INVALID": IDLE, "RUNNING": RUNNING, "SUCCESS": SUCCESS, "FAILURE": FAILURE}
HEARTBEAT_TIMEOUT_S = 5.0  # BT.CPP's max_heartbeat_delay
_TRANSITIONS_KEPT = 1000  # as BT.CPP


def request_header(kind: bytes, request_id: int) -> bytes:
    """The first part of a request."""
    return REQUEST_HEADER.pack(PROTOCOL_ID, kind[0], request_id)


def parse_reply_header(data: bytes) -> tuple[int, bytes, int, bytes]:
    """(protocol, type, request id, tree uuid) of a reply's first part."""
    if len(data) != REPLY_HEADER_SIZE:
        raise ValueError(f"reply header of {len(data)} bytes, expected {REPLY_HEADER_SIZE}")
    protocol, kind, rid = REQUEST_HEADER.unpack_from(data)
    return protocol, bytes([kind]), rid, data[REQUEST_HEADER.size :]


def parse_status(data: bytes) -> list[tuple[int, int]]:
    """(uid, status) pairs of a status reply."""
    if len(data) % 3:
        raise ValueError(f"status buffer of {len(data)} bytes is not 3 bytes per node")
    return [struct.unpack_from("<HB", data, i) for i in range(0, len(data), 3)]


def encode_transition(t_us: int, uid: int, status: int) -> bytes:
    return struct.pack("<Q", t_us)[:6] + struct.pack("<HB", uid, status)


def parse_transitions(data: bytes) -> list[tuple[int, int, int]]:
    """(microseconds, uid, status) of a transitions reply."""
    out = []
    for i in range(0, len(data) - len(data) % 9, 9):
        t_us = int.from_bytes(data[i : i + 6], "little")
        uid, status = struct.unpack_from("<HB", data, i + 6)
        out.append((t_us, uid, status))
    return out


def _uuid4() -> bytes:
    b = bytearray(secrets.token_bytes(16))
    b[6] = (b[6] & 0x4F) | 0x40  # version 4, as BT.CPP's CreateRandomUUID
    b[8] = (b[8] & 0xBF) | 0x80
    return bytes(b)


class Groot2Server:
    """The Groot2 monitor of one tree; ``publish`` after every tick.

    :param spec: the validated tree the executive runs.
    :param port: request/reply port (the publisher binds ``port + 1``).
    :param host: interface to bind, ``*`` for all (as BT.CPP).
    :raises InputError: the ports cannot be bound (in use, bad host).
    """

    def __init__(self, spec: NodeSpec, port: int = DEFAULT_PORT, host: str = "*") -> None:
        self.tree: MonitorTree = monitor_tree(spec)
        self.port = port
        self.uuid = _uuid4()
        self._xml = self.tree.xml.encode()
        n = len(self.tree.nodes)
        self._uids = [node.uid for node in self.tree.nodes]
        self._index = [node.index for node in self.tree.nodes]
        self._codes = bytearray(n)  # BT.CPP status per buffer position
        self._status = self._buffer()
        self._blackboard: dict[str, Any] = {}
        self._main_name = self._main_tree_name()
        self._lock = threading.Lock()
        self._recording = False
        self._record_t0: float | None = None
        self._transitions: deque[bytes] = deque(maxlen=_TRANSITIONS_KEPT)
        self._last_request = -float("inf")
        self._now_t = 0.0
        self._stop = threading.Event()
        self._ctx = zmq.Context()
        self._rep = self._ctx.socket(zmq.REP)
        self._pub = self._ctx.socket(zmq.PUB)
        for s in (self._rep, self._pub):
            s.setsockopt(zmq.LINGER, 0)
            s.setsockopt(zmq.SNDTIMEO, 1000)
        try:
            self._rep.bind(f"tcp://{host}:{port}")
            self._pub.bind(f"tcp://{host}:{port + 1}")
        except zmq.ZMQError as exc:
            self._ctx.destroy(linger=0)
            raise InputError(
                f"--groot {port}: cannot listen on {host}:{port}/{port + 1}: {exc}"
            ) from None
        self._thread = threading.Thread(target=self._serve, name="groot2-server", daemon=True)
        self._thread.start()

    def _main_tree_name(self) -> str:
        import xml.etree.ElementTree as ET

        first = ET.fromstring(self.tree.xml).find("BehaviorTree")
        return first.get("ID", "") if first is not None else ""

    def _buffer(self) -> bytes:
        return b"".join(
            struct.pack("<HB", u, c) for u, c in zip(self._uids, self._codes, strict=True)
        )

    # --- fed by the executive's thread --------------------------------------------------
    def publish(
        self, t: float, statuses: Sequence[str], blackboard: Mapping[str, Any] | None = None
    ) -> None:
        """New node statuses after a tick.

        :param t: mission time, s.
        :param statuses: py_trees status values (``SUCCESS`` ...) by pre-order position of
            the tree's nodes (the telemetry's node uid).
        :param blackboard: JSON-able mission state for Groot2's blackboard view.
        """
        with self._lock:
            t0 = self._record_t0 if self._recording else None
        changes: list[bytes] = []
        codes = self._codes
        for i, index in enumerate(self._index):
            new = BTCPP_STATUS[statuses[index]]
            old = codes[i]
            if new == IDLE:
                # a reset node shows what it finished with (BT.CPP's IDLE_FROM_*)
                new = old + 10 if old in (RUNNING, SUCCESS, FAILURE) else old
            if new != old:
                codes[i] = new
                if t0 is not None:
                    t_us = max(0, round((t - t0) * 1e6))
                    changes.append(
                        encode_transition(t_us, self._uids[i], new % 10 if new < 10 else IDLE)
                    )
        buffer = self._buffer()
        with self._lock:
            self._status = buffer
            self._now_t = t
            if blackboard is not None:
                self._blackboard = dict(blackboard)
            if self._recording:
                self._transitions.extend(changes)

    # --- the server thread --------------------------------------------------------------
    @property
    def connected(self) -> bool:
        """Whether a client (Groot2) asked something within the heartbeat timeout."""
        return time.monotonic() - self._last_request < HEARTBEAT_TIMEOUT_S

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                if not self._rep.poll(100):
                    continue
                request = self._rep.recv_multipart()
            except zmq.ZMQError:
                break
            self._last_request = time.monotonic()
            try:
                reply = self._answer(request)
            except Exception as exc:  # a bad request must not stop the server
                reply = [b"error", str(exc).encode()]
            try:
                self._rep.send_multipart(reply)
            except zmq.ZMQError:
                break

    def _answer(self, request: list[bytes]) -> list[bytes]:
        if not request or len(request[0]) != REQUEST_HEADER.size:
            return [b"error", b"wrong request header"]
        _protocol, kind_byte, rid = REQUEST_HEADER.unpack(request[0])
        kind = bytes([kind_byte])
        header = REQUEST_HEADER.pack(PROTOCOL_ID, kind_byte, rid) + self.uuid
        if kind == FULLTREE:
            return [header, self._xml]
        if kind == STATUS:
            with self._lock:
                return [header, self._status]
        if kind == BLACKBOARD:
            if len(request) != 2:
                return [b"error", b"must be 2 parts message"]
            names = [n for n in request[1].decode().split(";") if n]
            with self._lock:
                state = dict(self._blackboard)
            dump = {n: (state if n == self._main_name else {}) for n in names}
            return [header, msgpack.packb(dump)]
        if kind == TOGGLE_RECORDING:
            if len(request) != 2:
                return [b"error", b"must be 2 parts message"]
            cmd = request[1].decode()
            with self._lock:
                if cmd == "start":
                    self._recording = True
                    self._record_t0 = self._now_t
                    self._transitions.clear()
                    return [header, str(round(time.time() * 1e6)).encode()]
                self._recording = False
            return [header]
        if kind == GET_TRANSITIONS:
            with self._lock:
                data = b"".join(self._transitions)
                self._transitions.clear()
            return [header, data]
        if kind == HOOKS_DUMP:
            return [header, b"[]"]
        if kind in (REMOVE_ALL_HOOKS, DISABLE_ALL_HOOKS):
            return [header]
        if kind in (HOOK_INSERT, HOOK_REMOVE, BREAKPOINT_UNLOCK):
            return [
                b"error",
                b"breakpoints are not supported: Ariadne's executive alone ticks the tree",
            ]
        return [b"error", b"Request not recognized"]

    def close(self) -> None:
        """Stop the server thread and release the ports."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._ctx.destroy(linger=0)


class Groot2Observer:
    """The executive's telemetry observer that feeds a :class:`Groot2Server`.

    Subscribes like any observer (``on_start``/``on_event``/``on_tick``/``on_end``); the
    server starts with the mission (it needs the tree) and stops after it.
    """

    critical = False

    def __init__(self, port: int = DEFAULT_PORT, host: str = "*") -> None:
        self.port = port
        self.host = host
        self.server: Groot2Server | None = None

    def on_start(self, start: Any) -> None:
        self.server = Groot2Server(start.spec, self.port, self.host)
        log.info("Groot2 monitor on port %d (connect Groot2 to this host)", self.port)

    def on_event(self, event: Any) -> None:
        pass

    def on_tick(self, snapshot: Any) -> None:
        if self.server is None:
            return
        state = {
            "t": snapshot.t,
            "phase": snapshot.phase,
            "homing_mode": snapshot.homing_mode,
            "distance_home_m": snapshot.distance_home_m,
            "keyframes": snapshot.keyframes,
            "checks": snapshot.checks,
            "inconsistent": snapshot.inconsistent,
        }
        self.server.publish(snapshot.t, [n.status for n in snapshot.nodes], state)

    def on_end(self, end: Any) -> None:
        if self.server is not None:
            self.server.close()
            self.server = None
