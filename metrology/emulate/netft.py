"""An ATI Net F/T on the loopback interface: the RDT stream over UDP and the configuration page
(netftapi2.xml) that gives the counts per unit, fed with the simulated sensor's samples.

RDT, as ATI's Net F/T manual specifies it: a request is 8 bytes, big-endian — u16 header 0x1234,
u16 command (0 stop, 2 start real-time streaming, 0x42 set software bias), u32 sample count (0:
without end); each record is 36 bytes, big-endian — u32 rdt_sequence, u32 ft_sequence, u32 status,
then Fx Fy Fz Tx Ty Tz as i32 counts (value × counts per unit).
"""

from __future__ import annotations

import http.server
import ipaddress
import socket
import struct
import threading

import numpy as np

LOOPBACK = "127.0.0.1"
RDT_HEADER = 0x1234
CMD_STOP, CMD_START, CMD_BIAS = 0x0000, 0x0002, 0x0042
REQUEST = struct.Struct(">HHI")
RECORD = struct.Struct(">III6i")
COUNTS_PER_FORCE = 1_000_000  # counts per N
COUNTS_PER_TORQUE = 1_000_000  # counts per N·m
COUNTS_PER_UNIT = np.array([COUNTS_PER_FORCE] * 3 + [COUNTS_PER_TORQUE] * 3, dtype=np.float64)
CONFIG_XML = (
    '<?xml version="1.0" encoding="ISO-8859-1"?>\n'
    "<netft><setcfgsel>0</setcfgsel><cfgnam>metrology emulator</cfgnam>"
    f"<cfgcpf>{COUNTS_PER_FORCE}</cfgcpf><cfgcpt>{COUNTS_PER_TORQUE}</cfgcpt>"
    "<scfgfu>N</scfgfu><scfgtu>N-m</scfgtu><cfgcalsn>FT-EMULATED</cfgcalsn></netft>\n"
).encode("ascii")


def check_loopback(host: str) -> None:
    """The emulators serve the loopback interface only (127.0.0.0/8, any of its addresses)."""
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
        raise ValueError(
            f"the emulators serve the loopback interface only (127.x.x.x), not {host!r}"
        )


class NetFTEmulator:
    """The RDT server and the configuration page; `send(force_n, torque_nmm)` streams one record
    to the client that asked for streaming (the simulated sensor's rate)."""

    def __init__(self, rdt_port: int = 49152, http_port: int = 80, host: str = LOOPBACK):
        check_loopback(host)
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind((host, rdt_port))
        self.udp.settimeout(0.1)
        self.http = http.server.ThreadingHTTPServer((host, http_port), _ConfigPage)
        self.rdt_port, self.http_port = self.udp.getsockname()[1], self.http.server_address[1]
        self._peer: tuple[str, int] | None = None
        self._remaining = 0
        self._sequence = 0
        self._bias = np.zeros(6)
        self._last = np.zeros(6)
        self._running = True
        self.silent = False  # a fault: no records go out
        self.reorder_next = False  # a fault: the next two records go out swapped
        self._held: bytes | None = None
        self._lock = threading.Lock()
        self._threads = [
            threading.Thread(target=self._requests, name="netft-rdt", daemon=True),
            threading.Thread(target=self.http.serve_forever, name="netft-http", daemon=True),
        ]
        for t in self._threads:
            t.start()

    def send(self, force_n: np.ndarray, torque_nmm: np.ndarray) -> None:
        """One sample (sensor frame, N and N·mm) to the streaming client, if there is one."""
        w = np.r_[force_n, np.asarray(torque_nmm) / 1000.0]
        with self._lock:
            self._last = w
            peer = self._peer
            if peer is None or self.silent:
                return
            self._sequence += 1
            counts = np.rint((w - self._bias) * COUNTS_PER_UNIT).astype(np.int64)
            record = RECORD.pack(self._sequence, self._sequence, 0, *counts.tolist())
            if self.reorder_next and self._held is None:
                self._held = record
                return
            if self._remaining:
                self._remaining -= 1
                if not self._remaining:
                    self._peer = None
        try:
            self.udp.sendto(record, peer)
            if self._held is not None:
                held, self._held, self.reorder_next = self._held, None, False
                self.udp.sendto(held, peer)
        except OSError:
            pass

    def _requests(self) -> None:
        while self._running:
            try:
                data, peer = self.udp.recvfrom(64)
            except TimeoutError:
                continue
            except OSError:
                return
            if len(data) < REQUEST.size:
                continue
            header, command, count = REQUEST.unpack_from(data)
            if header != RDT_HEADER:
                continue
            with self._lock:
                if command == CMD_START:
                    self._peer, self._remaining = peer, count
                elif command == CMD_STOP:
                    self._peer = None
                elif command == CMD_BIAS:
                    self._bias = self._last.copy()

    def close(self) -> None:
        self._running = False
        self.http.shutdown()
        self.http.server_close()
        self.udp.close()
        for t in self._threads:
            t.join(2.0)


class _ConfigPage(http.server.BaseHTTPRequestHandler):
    def do_GET(self) -> None:  # noqa: N802 - http.server's name
        if self.path.split("?")[0] != "/netftapi2.xml":
            self.send_error(404)
            return
        self.send_response(200)
        self.send_header("Content-Type", "text/xml")
        self.send_header("Content-Length", str(len(CONFIG_XML)))
        self.end_headers()
        self.wfile.write(CONFIG_XML)

    def log_message(self, format: str, *args) -> None:  # noqa: A002 - http.server's name
        pass
