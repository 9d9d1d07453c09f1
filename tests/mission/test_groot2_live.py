"""``ariadne run --groot PORT``: a Groot2 client watches a real (short) simulated mission."""

from __future__ import annotations

import threading
import xml.etree.ElementTree as ET
from pathlib import Path

from behaviors.btcpp import monitor_tree
from behaviors.loader import load_tree_spec
from mission.cli import _optional_values, main
from tests.mission.test_groot2 import Client, free_port_pair, statuses


def test_groot_without_a_port_is_the_default_port() -> None:
    assert _optional_values(["run", "--groot"]) == ["run", "--groot", "1667"]
    assert _optional_values(["run", "--groot", "--json"]) == ["run", "--groot", "1667", "--json"]
    assert _optional_values(["run", "--groot", "1777"]) == ["run", "--groot", "1777"]


def test_groot2_client_watches_a_mission(tmp_path: Path) -> None:
    port = free_port_pair()
    seen: list[list[tuple[int, int]]] = []
    xml: list[bytes] = []
    done = threading.Event()

    def watch() -> None:
        client = Client(port)
        client.sock.setsockopt(__import__("zmq").RCVTIMEO, 500)
        try:
            while not done.is_set():
                try:
                    if not xml:
                        xml.append(client.ask("T")[1][0])
                    seen.append(statuses(client.ask("S")[1][0]))
                except Exception:  # not serving yet / already stopped: reconnect
                    client.close()
                    client = Client(port)
                    client.sock.setsockopt(__import__("zmq").RCVTIMEO, 500)
                done.wait(0.05)
        finally:
            client.close()

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        code = main(
            [
                "run",
                "--world",
                "office",
                "--seed",
                "1",
                "--explore-time",
                "8",
                "--json",
                "--record",
                str(tmp_path / "rec"),
                "--groot",
                str(port),
            ]
        )
    finally:
        done.set()
        watcher.join(5)
    assert code in (0, 1)
    spec = load_tree_spec("default")
    expected = monitor_tree(spec)
    assert xml and ET.fromstring(xml[0]).find("BehaviorTree") is not None
    assert xml[0].decode() == expected.xml
    explore = next(n.uid for n in expected.nodes if spec.walk()[n.index].kind == "Explore")
    codes = [dict(s)[explore] for s in seen]
    assert 1 in codes  # watched while exploring
    home = next(n.uid for n in expected.nodes if spec.walk()[n.index].name == "go_home")
    assert any(dict(s)[home] != 0 for s in seen)  # and while going home
