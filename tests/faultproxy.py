"""A user-space fault-injecting proxy for one process's link to the Zenoh router.

The kernel here has no netem, so faults are injected by a proxy between a process and the
router: the process dials the proxy, the proxy dials the router.

    faults = Faults(delay_s=0.05, jitter_s=0.01)
    with TcpFaultProxy(("10.77.1.1", 7500), ("127.0.0.1", 7447), faults):   # tcp/ link
        ...
    with UdpFaultProxy(("10.77.1.1", 7500), ("127.0.0.1", 7448), Faults(loss=0.1)):
        ...                                                                 # udp/ link

TCP (a byte stream: nothing can be lost without breaking Zenoh's framing):
  delay and jitter (order kept), a bandwidth cap, stalls (bytes held, then delivered) and
  cuts (every connection closed, new ones refused while cut).
UDP (Zenoh's best-effort link): delay and jitter (order kept), random loss of whole datagrams
(each one is one Zenoh batch), a bandwidth cap (datagrams over the cap are dropped, as a full
radio queue would) and cuts (every datagram dropped while cut).

`Faults` may be changed while the proxy runs; every drop is counted in `stats`.
"""

from __future__ import annotations

import heapq
import itertools
import random
import select
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field

Address = tuple[str, int]


@dataclass
class Faults:
    delay_s: float = 0.0
    jitter_s: float = 0.0
    """Uniform in [-jitter_s, +jitter_s] on top of delay_s (never below zero)."""
    loss: float = 0.0
    """UDP only: probability that a datagram is dropped (each direction)."""
    bandwidth_bps: float | None = None
    """Bytes per second in each direction; None = unlimited."""
    stalled: bool = False
    """TCP: hold everything (delivered when the stall ends). UDP: same as cut."""
    cut: bool = False
    """Link down: TCP closes and refuses connections; UDP drops every datagram."""


@dataclass
class ProxyStats:
    forwarded: int = 0
    dropped_loss: int = 0
    dropped_cut: int = 0
    dropped_bandwidth: int = 0
    connections: int = 0
    refused: int = 0
    bytes: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def add(self, name: str, n: int = 1) -> None:
        with self.lock:
            setattr(self, name, getattr(self, name) + n)


class _Proxy:
    def __init__(self, listen: Address, target: Address, faults: Faults | None = None,
                 seed: int = 0) -> None:
        self.listen, self.target = listen, target
        self.faults = faults or Faults()
        self.stats = ProxyStats()
        self.rng = random.Random(seed)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def _delay(self) -> float:
        f = self.faults
        jitter = self.rng.uniform(-f.jitter_s, f.jitter_s) if f.jitter_s > 0 else 0.0
        return max(f.delay_s + jitter, 0.0)

    def _thread(self, target, *args) -> None:
        thread = threading.Thread(target=target, args=args, daemon=True)
        thread.start()
        self._threads.append(thread)

    def cut_for(self, seconds: float) -> None:
        """Cut the link now and restore it after `seconds` (returns at once)."""
        self.faults.cut = True
        timer = threading.Timer(seconds, lambda: setattr(self.faults, "cut", False))
        timer.daemon = True
        timer.start()

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def start(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self._stop.set()


class TcpFaultProxy(_Proxy):
    """Forwards TCP connections from `listen` to `target` with delay, caps, stalls, cuts."""

    def start(self) -> None:
        self._server = socket.create_server(self.listen, reuse_port=False)
        self._server.settimeout(0.1)
        self._conns: list[socket.socket] = []
        self._lock = threading.Lock()
        self._was_cut = False
        self._thread(self._accept_loop)

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            if self.faults.cut and not self._was_cut:
                self._close_all()
            self._was_cut = self.faults.cut
            try:
                client, _ = self._server.accept()
            except (TimeoutError, OSError):
                continue
            if self.faults.cut:
                self.stats.add("refused")
                client.close()
                continue
            try:
                upstream = socket.create_connection(self.target, timeout=2.0)
            except OSError:
                self.stats.add("refused")
                client.close()
                continue
            for s in (client, upstream):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                s.settimeout(None)
            with self._lock:
                self._conns += [client, upstream]
            self.stats.add("connections")
            for src, dst in ((client, upstream), (upstream, client)):
                queue: deque[tuple[float, bytes]] = deque()
                ready = threading.Condition()
                self._thread(self._read, src, dst, queue, ready)
                self._thread(self._write, dst, src, queue, ready)

    def _read(self, src: socket.socket, dst: socket.socket, queue: deque,
              ready: threading.Condition) -> None:
        last_release = 0.0
        while not self._stop.is_set():
            try:
                data = src.recv(65536)
            except OSError:
                data = b""
            with ready:
                if not data:
                    queue.append((0.0, b""))
                    ready.notify()
                    return
                last_release = max(last_release, time.monotonic() + self._delay())
                queue.append((last_release, data))
                ready.notify()

    def _write(self, dst: socket.socket, src: socket.socket, queue: deque,
               ready: threading.Condition) -> None:
        next_free = 0.0
        while not self._stop.is_set():
            with ready:
                while not queue and not self._stop.is_set():
                    ready.wait(0.1)
                if not queue:
                    continue
                release, data = queue.popleft()
            if not data:
                break
            while not self._stop.is_set() and (self.faults.stalled or
                                                time.monotonic() < release):
                time.sleep(min(max(release - time.monotonic(), 0.0005), 0.01))
            bps = self.faults.bandwidth_bps
            if bps:
                now = time.monotonic()
                next_free = max(next_free, now) + len(data) / bps
                if next_free > now:
                    time.sleep(next_free - now)
            try:
                dst.sendall(data)
            except OSError:
                break
            self.stats.add("forwarded")
            self.stats.add("bytes", len(data))
        for s in (dst, src):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def _close_all(self) -> None:
        with self._lock:
            conns, self._conns = self._conns, []
        for s in conns:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()

    def close(self) -> None:
        super().close()
        self._close_all()
        self._server.close()


class UdpFaultProxy(_Proxy):
    """Forwards UDP datagrams from `listen` to `target`, one upstream socket per client.

    reset_flows_on_cut: a cut closes the upstream sockets, so the router sees the client
    come back from a new address (as after a NAT or radio re-association).
    """

    reset_flows_on_cut = True

    def start(self) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(self.listen)
        self._upstreams: dict[Address, socket.socket] = {}
        self._heap: list[tuple[float, int, socket.socket, bytes, Address | None]] = []
        self._heap_lock = threading.Condition()
        self._counter = itertools.count()
        self._next_free = {"up": 0.0, "down": 0.0}
        self._last_release = {"up": 0.0, "down": 0.0}
        self._thread(self._pump)
        self._thread(self._release_loop)

    def _admit(self, direction: str, size: int) -> bool:
        f = self.faults
        if f.cut or f.stalled:
            self.stats.add("dropped_cut")
            return False
        if f.loss > 0 and self.rng.random() < f.loss:
            self.stats.add("dropped_loss")
            return False
        if f.bandwidth_bps:
            now = time.monotonic()
            free = max(self._next_free[direction], now)
            if free - now > 0.2:  # more than 200 ms queued: the radio drops it
                self.stats.add("dropped_bandwidth")
                return False
            self._next_free[direction] = free + size / f.bandwidth_bps
            return True
        return True

    def _schedule(self, direction: str, sock: socket.socket, data: bytes,
                  addr: Address | None) -> None:
        if not self._admit(direction, len(data)):
            return
        # Jitter keeps the order, as on one radio link: Zenoh's best-effort channel drops a
        # frame older than the last one received, so reordering would be loss (declarations
        # included: a reordered declaration was lost for good and a rejoin never happened).
        release = max(time.monotonic() + self._delay(), self._last_release[direction])
        if self.faults.bandwidth_bps:
            release = max(release, self._next_free[direction])
        self._last_release[direction] = release
        with self._heap_lock:
            heapq.heappush(self._heap, (release, next(self._counter), sock, data, addr))
            self._heap_lock.notify()

    def _pump(self) -> None:
        while not self._stop.is_set():
            if self.faults.cut and self.reset_flows_on_cut and self._upstreams:
                for flow in self._upstreams.values():  # a cut forgets the flows (NAT)
                    flow.close()
                self._upstreams.clear()
            sockets = [self._sock, *self._upstreams.values()]
            try:
                readable, _, _ = select.select(sockets, [], [], 0.1)
            except (OSError, ValueError):
                continue
            for s in readable:
                try:
                    data, addr = s.recvfrom(65536)
                except OSError:
                    continue
                if s is self._sock:
                    upstream = self._upstreams.get(addr)
                    if upstream is None:
                        upstream = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                        upstream.connect(self.target)
                        self._upstreams[addr] = upstream
                        self.stats.add("connections")
                    self._schedule("up", upstream, data, None)
                else:
                    client = next(a for a, u in self._upstreams.items() if u is s)
                    self._schedule("down", self._sock, data, client)

    def _release_loop(self) -> None:
        while not self._stop.is_set():
            with self._heap_lock:
                while not self._heap and not self._stop.is_set():
                    self._heap_lock.wait(0.1)
                if not self._heap:
                    continue
                release = self._heap[0][0]
                now = time.monotonic()
                if release > now:
                    self._heap_lock.wait(min(release - now, 0.01))
                    continue
                _, _, sock, data, addr = heapq.heappop(self._heap)
            try:
                if addr is None:
                    sock.send(data)
                else:
                    sock.sendto(data, addr)
                self.stats.add("forwarded")
                self.stats.add("bytes", len(data))
            except OSError:
                pass

    def close(self) -> None:
        super().close()
        time.sleep(0.15)
        for s in [self._sock, *self._upstreams.values()]:
            s.close()
