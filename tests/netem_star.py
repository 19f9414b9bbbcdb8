"""A star network between network namespaces, with netem's faults applied in user space.

Each node is a TUN device (layer 3) in its own namespace, with an address on one /24; this
process is the switch in the middle: it reads every IPv4 packet a node sends and writes it to
the node that owns the destination address after a delay drawn uniformly from delay ± jitter
(packets overtake each other, as with netem's jitter), dropping `loss` of them at random. A
partition cuts one node's link: everything to or from it is dropped (a pulled cable: the
node's own interface stays up and its connections hang until they time out or the link
returns). Nodes named in `clean` (the test's own observer) get no faults.

Why not `tc qdisc ... netem`: the kernels these tests run on are built without sch_netem
(CONFIG_NET_SCH_NETEM is not set), and no module can be loaded. The kernels' TCP stacks on
either side are the real ones; only the link is emulated.

    python tests/netem_star.py CONFIG.json

CONFIG: {"nodes": [{"name", "netns" (null: this namespace), "address"}], "prefix": 24,
"delay_ms", "jitter_ms", "loss", "seed", "clean": [names]}. It prints "ready" once every link
is up, then reads commands on stdin: "down NAME", "up NAME", "stats" (one JSON line of
counters), "quit". The TUN devices vanish with the process.
"""

from __future__ import annotations

import fcntl
import heapq
import json
import os
import random
import selectors
import struct
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Any

TUNSETIFF = 0x400454CA
IFF_TUN = 0x0001
IFF_NO_PI = 0x1000


@dataclass
class Node:
    name: str
    address: str
    netns: str | None
    fd: int = -1
    device: str = ""


@dataclass
class Star:
    nodes: list[Node]
    delay_s: float
    jitter_s: float
    loss: float
    clean: set[str]
    rng: random.Random
    down: set[str] = field(default_factory=set)
    counts: dict[str, int] = field(
        default_factory=lambda: {"forwarded": 0, "lost": 0, "partitioned": 0, "unroutable": 0}
    )

    def __post_init__(self) -> None:
        self.by_address = {bytes(map(int, n.address.split("."))): n for n in self.nodes}
        self.by_fd = {n.fd: n for n in self.nodes}
        self.queue: list[tuple[float, int, int, bytes]] = []
        self._seq = 0

    def receive(self, src: Node, packet: bytes) -> None:
        if len(packet) < 20 or packet[0] >> 4 != 4:
            return  # IPv6 router solicitations and the like: not part of the test
        dst = self.by_address.get(packet[16:20])
        if dst is None:
            self.counts["unroutable"] += 1
            return
        if src.name in self.down or dst.name in self.down:
            self.counts["partitioned"] += 1
            return
        if src.name in self.clean or dst.name in self.clean:
            self._schedule(time.monotonic(), dst, packet)
            return
        if self.rng.random() < self.loss:
            self.counts["lost"] += 1
            return
        delay = self.rng.uniform(self.delay_s - self.jitter_s, self.delay_s + self.jitter_s)
        self._schedule(time.monotonic() + max(0.0, delay), dst, packet)

    def _schedule(self, at: float, dst: Node, packet: bytes) -> None:
        self._seq += 1
        heapq.heappush(self.queue, (at, self._seq, dst.fd, packet))

    def send_due(self) -> float | None:
        """Write the packets that are due; the seconds until the next one (None: none)."""
        now = time.monotonic()
        while self.queue and self.queue[0][0] <= now:
            _, _, fd, packet = heapq.heappop(self.queue)
            dst = self.by_fd[fd]
            if dst.name in self.down:  # cut while in flight
                self.counts["partitioned"] += 1
                continue
            try:
                os.write(fd, packet)
                self.counts["forwarded"] += 1
            except OSError:
                self.counts["unroutable"] += 1
        return self.queue[0][0] - now if self.queue else None


def _ip(*args: str, netns: str | None = None) -> None:
    cmd = ["ip", *(("-n", netns) if netns else ()), *args]
    subprocess.run(cmd, check=True, capture_output=True)


def open_tun(node: Node, index: int, prefix: int) -> None:
    node.device = f"ns{os.getpid() % 100000}t{index}"
    node.fd = os.open("/dev/net/tun", os.O_RDWR | os.O_NONBLOCK)
    fcntl.ioctl(node.fd, TUNSETIFF, struct.pack("16sH", node.device.encode(), IFF_TUN | IFF_NO_PI))
    if node.netns:
        _ip("link", "set", "dev", node.device, "netns", node.netns)
        _ip("link", "set", "lo", "up", netns=node.netns)
    _ip("addr", "add", f"{node.address}/{prefix}", "dev", node.device, netns=node.netns)
    _ip("link", "set", node.device, "up", netns=node.netns)


def command(star: Star, line: str) -> bool:
    """Carry out one command from stdin; False on quit."""
    words = line.split()
    if not words or words[0] == "quit":
        return False
    if words[0] == "down":
        star.down.add(words[1])
    elif words[0] == "up":
        star.down.discard(words[1])
    elif words[0] == "stats":
        print(json.dumps(star.counts), flush=True)
    return True


def main(argv: list[str]) -> int:
    with open(argv[0]) as f:
        config: dict[str, Any] = json.load(f)
    nodes = [Node(n["name"], n["address"], n.get("netns")) for n in config["nodes"]]
    for i, node in enumerate(nodes):
        open_tun(node, i, int(config.get("prefix", 24)))
    star = Star(
        nodes,
        delay_s=float(config.get("delay_ms", 0)) / 1000,
        jitter_s=float(config.get("jitter_ms", 0)) / 1000,
        loss=float(config.get("loss", 0.0)),
        clean=set(config.get("clean", [])),
        rng=random.Random(config.get("seed", 0)),
    )
    sel = selectors.DefaultSelector()
    for node in nodes:
        sel.register(node.fd, selectors.EVENT_READ, node)
    sel.register(sys.stdin, selectors.EVENT_READ, None)
    print("ready", flush=True)
    while True:
        wait = star.send_due()
        for key, _ in sel.select(timeout=wait):
            if key.data is None:
                if not command(star, sys.stdin.readline()):
                    print(json.dumps(star.counts), flush=True)
                    return 0
                continue
            src: Node = key.data
            while True:  # drain: a burst arrives in one wake-up
                try:
                    star.receive(src, os.read(src.fd, 65535))
                except BlockingIOError:
                    break


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
