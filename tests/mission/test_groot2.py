"""Groot2 monitor conformance: one protocol client, two servers.

The client below is written from BehaviorTree.CPP's ``groot2_protocol.h`` alone (6-byte
request header, 22-byte reply header with the tree UUID, 3 bytes per node of status). It
queries BT.CPP's own ``Groot2Publisher`` (through behaviortreepy) on an exported shipped
tree and Ariadne's server on the same tree: both answers must parse the same way, the tree
XML must be the same node for node (element, name, ``_uid``, subtree paths), and Ariadne's
statuses must follow the ticks of the py_trees tree the executive runs.
"""

from __future__ import annotations

import random
import socket
import struct
import xml.etree.ElementTree as ET
from typing import Any

import behaviortreepy as btcpp
import msgpack
import py_trees
import pytest
import zmq
from py_trees.common import Status

from behaviors.btcpp import export_xml, preorder
from behaviors.loader import NodeSpec, build, load_tree_spec
from mission.groot2 import Groot2Observer, Groot2Server
from perception.errors import InputError
from tests.behaviors.test_btcpp_real import factory, without_ariadne_ports

# --- a protocol client from the header -------------------------------------------------------


class Client:
    def __init__(self, port: int) -> None:
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.REQ)
        self.sock.setsockopt(zmq.RCVTIMEO, 5000)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.connect(f"tcp://127.0.0.1:{port}")

    def ask(self, kind: str, payload: bytes | None = None) -> tuple[dict[str, Any], list[bytes]]:
        rid = random.getrandbits(32)
        header = struct.pack("<BBI", 2, ord(kind), rid)  # protocol, type, unique_id
        self.sock.send_multipart([header] if payload is None else [header, payload])
        parts = self.sock.recv_multipart()
        if parts[0] == b"error":
            return {"error": parts[1].decode()}, []
        assert len(parts[0]) == 6 + 16, parts[0]
        protocol, rtype, rrid = struct.unpack_from("<BBI", parts[0])
        assert (protocol, chr(rtype), rrid) == (2, kind, rid)
        return {"tree_id": parts[0][6:]}, parts[1:]

    def close(self) -> None:
        self.ctx.destroy(linger=0)


def statuses(buf: bytes) -> list[tuple[int, int]]:
    assert len(buf) % 3 == 0
    return [struct.unpack_from("<HB", buf, i) for i in range(0, len(buf), 3)]


def tree_shape(xml: bytes) -> list[tuple[str, ...]]:
    """What Groot2 draws: each BehaviorTree instance and each node with its uid."""
    root = ET.fromstring(xml)
    out: list[tuple[str, ...]] = []
    for bt in root.findall("BehaviorTree"):
        out.append(("BehaviorTree", bt.get("ID", ""), bt.get("_fullpath", "")))
        for e in bt.iter():
            if e is bt:
                continue
            if e.tag == "SubTree":
                out.append(("SubTree", e.get("ID", ""), e.get("_fullpath", ""), e.get("_uid", "")))
            else:
                out.append((e.tag, e.get("name", ""), e.get("_uid", "")))
    return out


def free_port_pair() -> int:
    for _ in range(50):
        port = random.randint(20000, 60000)
        ok = True
        for p in (port, port + 1):
            with socket.socket() as s:
                try:
                    s.bind(("127.0.0.1", p))
                except OSError:
                    ok = False
        if ok:
            return port
    raise RuntimeError("no free ports")


# --- the two servers ------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["map_only", "default"])
def test_btcpp_publisher_and_ariadne_server_answer_alike(name: str) -> None:
    spec = load_tree_spec(name)
    tree = factory().create_tree_from_text(without_ariadne_ports(export_xml(spec)))
    tree.tick_once()
    p_bt, p_ar = free_port_pair(), free_port_pair()
    publisher = btcpp.Groot2Publisher(tree, p_bt)
    server = Groot2Server(spec, p_ar, host="127.0.0.1")
    bt, ar = Client(p_bt), Client(p_ar)
    try:
        h_bt, (xml_bt,) = bt.ask("T")
        h_ar, (xml_ar,) = ar.ask("T")
        assert tree_shape(xml_ar) == tree_shape(xml_bt)
        uids = [int(e.get("_uid", 0)) for e in ET.fromstring(xml_ar).iter() if "_uid" in e.attrib]
        assert sorted(uids) == list(range(1, len(uids) + 1))
        _, (st_bt,) = bt.ask("S")
        _, (st_ar,) = ar.ask("S")
        assert [u for u, _ in statuses(st_ar)] == [u for u, _ in statuses(st_bt)]
        # heartbeat: the tree id stays, each reply echoes its request
        for client, first in ((bt, h_bt), (ar, h_ar)):
            again, _ = client.ask("S")
            assert again["tree_id"] == first["tree_id"] and len(first["tree_id"]) == 16
        assert ar.ask("S")[0]["tree_id"] != h_bt["tree_id"]
        assert server.connected
        # the hooks Groot2 sends on connect/disconnect parse the same way
        assert bt.ask("D")[1] == ar.ask("D")[1] == [b"[]"]
        assert bt.ask("A")[1] == ar.ask("A")[1] == []
        # a malformed request is an error reply, and the server goes on
        for client in (bt, ar):
            client.sock.send_multipart([b"xx"])
            assert client.sock.recv_multipart() == [b"error", b"wrong request header"]
            assert "tree_id" in client.ask("S")[0]
    finally:
        bt.close()
        ar.close()
        server.close()
        del publisher


STATUS_CODE = {Status.INVALID: 0, Status.RUNNING: 1, Status.SUCCESS: 2, Status.FAILURE: 3}


class Scripted(py_trees.behaviour.Behaviour):
    """A leaf whose results come from a script (one status per tick, then the last)."""

    def __init__(self, name: str, script: list[Status]) -> None:
        super().__init__(name)
        self.script = list(script)

    def update(self) -> Status:
        return self.script.pop(0) if len(self.script) > 1 else self.script[0]


def scripted(spec: NodeSpec) -> py_trees.behaviour.Behaviour:
    f, s, r = Status.FAILURE, Status.SUCCESS, Status.RUNNING
    scripts = {
        "Explore": [r, r, r, s],
        "IsHome": [f],
        "PlanPathHome": [s],
        "CheckPathConsistency": [s],
        "FollowPath": [r, r, s],
        "Stop": [s],
    }
    return Scripted(spec.name, scripts.get(spec.kind, [f]))


def test_ariadne_statuses_follow_the_ticks() -> None:
    spec = load_tree_spec("paper")
    root = build(spec, scripted)
    nodes = list(preorder(root))
    port = free_port_pair()
    server = Groot2Server(spec, port, host="127.0.0.1")
    client = Client(port)
    try:
        uid_index = {n.uid: n.index for n in server.tree.nodes}
        ever_done: set[int] = set()
        _, (buf,) = client.ask("S")
        assert all(code == 0 for _, code in statuses(buf))  # not ticked yet: IDLE
        client.ask("r", b"start")
        seen = []
        for tick in range(8):
            root.tick_once()
            server.publish(0.1 * (tick + 1), [n.status.value for n in nodes])
            _, (buf,) = client.ask("S")
            for uid, code in statuses(buf):
                node = nodes[uid_index[uid]]
                if node.status == Status.INVALID and uid in ever_done:
                    assert code in (11, 12, 13), (tick, node.name, code)
                else:
                    assert code == STATUS_CODE[node.status], (tick, node.name, code)
                if node.status != Status.INVALID:
                    ever_done.add(uid)
            seen.append(root.status)
            if root.status != Status.RUNNING:
                break
        assert seen[:4] == [Status.RUNNING] * 4 and seen[-1] == Status.SUCCESS
        _, (data,) = client.ask("t")
        trans = [
            (int.from_bytes(data[i : i + 6], "little"), *struct.unpack_from("<HB", data, i + 6))
            for i in range(0, len(data), 9)
        ]
        assert len(data) % 9 == 0 and trans
        assert [t for t, _, _ in trans] == sorted(t for t, _, _ in trans)
        explore = next(n.uid for n in server.tree.nodes if nodes[n.index].name == "Explore")
        assert [s for _, u, s in trans if u == explore][:2] == [1, 2]  # RUNNING, then SUCCESS
        _, (bb,) = client.ask("B", b"paper;explore_only::3")
        assert msgpack.unpackb(bb) == {"paper": {}, "explore_only::3": {}}
        assert client.ask("I", b"{}")[0]["error"].startswith("breakpoints are not supported")
    finally:
        client.close()
        server.close()


def test_observer_serves_the_telemetry_snapshots() -> None:
    class Start:
        spec = load_tree_spec("rewind_only")

    class Node:
        def __init__(self, status: str) -> None:
            self.status = status

    class Snap:
        t, phase, homing_mode, distance_home_m, keyframes, checks, inconsistent = (
            1.0,
            "exploring",
            None,
            3.5,
            4,
            0,
            0,
        )
        nodes = [Node("RUNNING")] + [Node("INVALID")] * (len(Start.spec.walk()) - 1)

    port = free_port_pair()
    obs = Groot2Observer(port, host="127.0.0.1")
    obs.on_start(Start())
    client = Client(port)
    try:
        obs.on_tick(Snap())
        _, (buf,) = client.ask("S")
        assert statuses(buf)[0] == (1, 1)
        _, (bb,) = client.ask("B", b"rewind_only")
        assert msgpack.unpackb(bb)["rewind_only"]["phase"] == "exploring"
        with pytest.raises(InputError, match="cannot listen"):
            Groot2Server(Start.spec, port, host="127.0.0.1")
    finally:
        client.close()
        obs.on_end(None)
