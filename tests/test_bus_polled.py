"""Polled subscriptions (transport.bus): samples wait in Zenoh until drain(), which decodes,
validates, sequence-checks and calls back on the caller's thread, in order; the ring keeps
the newest `capacity`; nothing arrives after undeclare. Real Zenoh sessions."""

from __future__ import annotations

import threading
import time
import uuid

import pytest

from protocol import keys
from protocol import messages as m
from tests.conftest import free_port
from transport.bus import Bus
from transport.zenoh_config import config_from_settings, open_session, peer_settings

pytestmark = pytest.mark.serial


def _bus(swarm: str, sender: str, listen: list[str], connect: list[str]) -> Bus:
    return Bus(open_session(config_from_settings(peer_settings(connect, listen))), swarm,
               sender)


def _drain_until(subscription, count: int, timeout_s: float = 10.0) -> int:
    got, deadline = 0, time.monotonic() + timeout_s
    while got < count and time.monotonic() < deadline:
        got += subscription.drain()
        time.sleep(0.01)
    return got


def test_a_polled_subscription_handles_samples_only_when_drained_in_order() -> None:
    swarm, port = f"p-{uuid.uuid4().hex[:8]}", free_port()
    receiver = _bus(swarm, "agent/0", [f"tcp/127.0.0.1:{port}"], [])
    sender = _bus(swarm, "gs", [], [f"tcp/127.0.0.1:{port}"])
    try:
        got: list[tuple[int, str]] = []
        subscription = receiver.subscribe(
            keys.gs_heartbeat(swarm), m.GsHeartbeat,
            lambda msg, _key: got.append((msg.seq, threading.current_thread().name)),
            polled=True, capacity=4)
        publisher = sender.publisher(keys.gs_heartbeat(swarm), m.GsHeartbeat)
        deadline = time.monotonic() + 10.0
        while not got and time.monotonic() < deadline:  # until the route exists
            publisher.put()
            time.sleep(0.05)
            subscription.drain()
        assert got, "no sample reached the polled subscription"
        got.clear()
        last = [publisher.put() for _ in range(10)][-1]
        time.sleep(0.5)
        assert not got  # nothing is handled before drain()
        assert subscription.drain() == 4  # the ring kept the newest 4 of the 10
        seqs = [seq for seq, _ in got]
        assert seqs == sorted(seqs) and seqs[-1] == last.seq
        assert {name for _, name in got} == {threading.current_thread().name}
        assert receiver.rejects.total == 0
        subscription.undeclare()
        publisher.put()
        time.sleep(0.3)
        assert subscription.drain() == 0
    finally:
        sender.close()
        receiver.close()
