"""The rig as an XCP slave on TCP (ASAM MCD-1 XCP 1.x on Ethernet), for CANape, INCA,
ControlDesk or pyXCP with the A2L `shev-dash a2l` writes (`xcp.a2l`, one memory image for both).

A packet is LEN and CTR (little-endian WORDs) and the command; a positive answer starts 0xFF,
an error 0xFE and its code. What a master may do, as the API's tokens allow (the port is as
closed as the API, loopback too): after CONNECT every resource is locked; GET_SEED and UNLOCK
with a key derived from a token (`key_of`: HMAC-SHA256 of the seed) open DAQ, which here is
measurement (UPLOAD, SHORT_UPLOAD: the view token or the session token), and CAL/PAG, which is
calibration (DOWNLOAD, SHORT_DOWNLOAD: the session token only: the drive right). A write goes
through the rig's own checks (`Rig.tune`, the same as the dashboard's and the API's): a value out
of range is answered ERR_OUT_OF_RANGE and the car keeps its own; every write is in the change
log as `xcp <peer>`. Measurements are the recorder's newest row as the measurement hub holds it
(the 10 ms raster). Not yet here: the DAQ lists (the A2L declares them for the slave to come).
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import socket
import socketserver
import struct
import threading

from sim_core.errors import InputError

from .a2l import MEASUREMENT_BASE, VALUE_BYTES, memory_image

MAX_CTO, MAX_DTO = 248, 1024
CAL_PAG, DAQ = 0x01, 0x04
ID_ADDRESS = 0xFFFF_0000  # where GET_ID puts the A2L's name for the master's UPLOAD
A2L_NAME = b"shev_dash"
SEED_BYTES = 16
ERR_CMD_SYNCH, ERR_CMD_UNKNOWN, ERR_CMD_SYNTAX, ERR_OUT_OF_RANGE = 0x00, 0x20, 0x21, 0x22
ERR_WRITE_PROTECTED, ERR_ACCESS_DENIED, ERR_ACCESS_LOCKED, ERR_SEQUENCE = 0x23, 0x24, 0x25, 0x29


class XcpError(Exception):
    def __init__(self, code: int):
        super().__init__(code)
        self.code = code


def key_of(token: str, resource: int, seed: bytes) -> bytes:
    """The key that unlocks `resource` for the holder of `token` (a master's seed-and-key function)."""
    return hmac.new(token.encode(), bytes([resource]) + seed, hashlib.sha256).digest()[:16]


class Session:
    """One master's connection: its state and its answers to each command."""

    def __init__(self, slave: XcpSlave, peer: str):
        self.slave, self.peer = slave, peer
        self.connected = False
        self.locked = CAL_PAG | DAQ
        self.mta = 0
        self.seeds: dict[int, bytes] = {}

    def answer(self, packet: bytes) -> bytes | None:
        """The answer to one command packet (None: no answer, as before CONNECT)."""
        if not packet:
            return None
        code = packet[0]
        if code == 0xFF:
            return self._connect()
        if not self.connected:
            return None
        handler = self.COMMANDS.get(code)
        try:
            if handler is None:
                raise XcpError(ERR_CMD_UNKNOWN)
            return b"\xff" + handler(self, packet)
        except XcpError as exc:
            return bytes([0xFE, exc.code])
        except (IndexError, struct.error):
            return bytes([0xFE, ERR_CMD_SYNTAX])

    def _connect(self) -> bytes:
        self.connected, self.locked, self.seeds = True, CAL_PAG | DAQ, {}
        return struct.pack("<BBBBHBB", 0xFF, CAL_PAG | DAQ, 0x00, MAX_CTO, MAX_DTO, 1, 1)

    def _disconnect(self, packet: bytes) -> bytes:
        self.connected, self.locked = False, CAL_PAG | DAQ
        return b""

    def _status(self, packet: bytes) -> bytes:
        return struct.pack("<BBBH", 0x00, self.locked, 0x00, 0)

    def _synch(self, packet: bytes) -> bytes:
        raise XcpError(ERR_CMD_SYNCH)

    def _comm_mode_info(self, packet: bytes) -> bytes:
        return bytes([0, 0, 0, 0, 0, 0, 0x10])

    def _get_id(self, packet: bytes) -> bytes:
        if packet[1] != 1:  # only the A2L's name (ASAM-MC2 file name without path and extension)
            return struct.pack("<BHI", 0, 0, 0)
        self.mta = ID_ADDRESS
        return struct.pack("<BHI", 0, 0, len(A2L_NAME))

    def _get_seed(self, packet: bytes) -> bytes:
        mode, resource = packet[1], packet[2]
        if mode != 0 or resource not in (CAL_PAG, DAQ):
            raise XcpError(ERR_OUT_OF_RANGE)
        if not self.locked & resource:
            return b"\x00"
        seed = self.seeds[resource] = secrets.token_bytes(SEED_BYTES)
        return bytes([len(seed)]) + seed

    def _unlock(self, packet: bytes) -> bytes:
        length = packet[1]
        key = packet[2:2 + length]
        if len(self.seeds) != 1:  # a key answers the one seed asked for last
            raise XcpError(ERR_SEQUENCE)
        resource, seed = self.seeds.popitem()
        tokens = self.slave.tokens_for(resource)
        if not any(hmac.compare_digest(key, key_of(token, resource, seed)) for token in tokens):
            self.connected = False  # a wrong key ends the session, as the standard has it
            raise XcpError(ERR_ACCESS_LOCKED)
        self.locked &= ~resource
        return bytes([self.locked])

    def _set_mta(self, packet: bytes) -> bytes:
        self.mta = struct.unpack_from("<I", packet, 4)[0]
        return b""

    def _upload(self, packet: bytes) -> bytes:
        n = packet[1]
        data = self._read(self.mta, n)
        self.mta += n
        return data

    def _short_upload(self, packet: bytes) -> bytes:
        n = packet[1]
        address = struct.unpack_from("<I", packet, 4)[0]
        return self._read(address, n)

    def _download(self, packet: bytes) -> bytes:
        n = packet[1]
        data = packet[2:2 + n]
        if len(data) != n:
            raise XcpError(ERR_CMD_SYNTAX)
        self._write(self.mta, data)
        self.mta += n
        return b""

    def _short_download(self, packet: bytes) -> bytes:
        n = packet[1]
        address = struct.unpack_from("<I", packet, 4)[0]
        data = packet[8:8 + n]
        if len(data) != n:
            raise XcpError(ERR_CMD_SYNTAX)
        self._write(address, data)
        return b""

    def _read(self, address: int, n: int) -> bytes:
        if n == 0 or n > MAX_CTO - 1:
            raise XcpError(ERR_OUT_OF_RANGE)
        if ID_ADDRESS <= address < ID_ADDRESS + len(A2L_NAME):
            return A2L_NAME[address - ID_ADDRESS:address - ID_ADDRESS + n].ljust(n, b"\x00")
        if self.locked & DAQ:
            raise XcpError(ERR_ACCESS_LOCKED)
        return self.slave.read(address, n)

    def _write(self, address: int, data: bytes) -> None:
        if self.locked & CAL_PAG:
            raise XcpError(ERR_ACCESS_LOCKED)
        self.slave.write(address, data, f"xcp {self.peer}")

    COMMANDS = {0xFE: _disconnect, 0xFD: _status, 0xFC: _synch, 0xFB: _comm_mode_info, 0xFA: _get_id,
                0xF8: _get_seed, 0xF7: _unlock, 0xF6: _set_mta, 0xF5: _upload, 0xF4: _short_upload,
                0xF0: _download, 0xED: _short_download}


class XcpSlave:
    """The XCP on TCP server of a rig (`service.rig.Rig`), on `host`:`port` (0: any free port),
    its masters let in as `policy` (`access.AccessPolicy`) lets the API's clients in."""

    def __init__(self, rig, policy, host: str = "127.0.0.1", port: int = 0):
        self.rig, self.policy = rig, policy
        slave = self

        class Handler(socketserver.BaseRequestHandler):
            def handle(self) -> None:
                slave.serve_master(self.request, f"{self.client_address[0]}:{self.client_address[1]}")

        class Server(socketserver.ThreadingTCPServer):
            daemon_threads = True
            allow_reuse_address = True

        self.server = Server((host, port), Handler)
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, name="shev-xcp", daemon=True)
        self.thread.start()

    @property
    def image(self):
        """The memory image of the car as it is now (a vehicle loaded since may have other tables)."""
        return memory_image(self.rig.runner.params)

    def tokens_for(self, resource: int) -> tuple[str, ...]:
        """The tokens whose key opens `resource`: calibration the session token's, measurement either."""
        if resource == CAL_PAG:
            return (self.policy.token,)
        return tuple(t for t in (self.policy.token, self.policy.view_token) if t)

    def serve_master(self, connection: socket.socket, peer: str) -> None:
        session, counter = Session(self, peer), 0
        connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with connection:
            while True:
                header = _receive(connection, 4)
                if header is None:
                    return
                length, _ = struct.unpack("<HH", header)
                if not 0 < length <= MAX_CTO:
                    return  # not a packet of this protocol: the connection ends
                packet = _receive(connection, length)
                if packet is None:
                    return
                answer = session.answer(packet)
                if answer is not None:
                    connection.sendall(struct.pack("<HH", len(answer), counter & 0xFFFF) + answer)
                    counter += 1

    def read(self, address: int, n: int) -> bytes:
        """`n` bytes of the memory image from `address`: measurements from the recorder's newest
        row, characteristics from the car's parameters now (float64, little endian)."""
        out = bytearray()
        while len(out) < n:
            cell, offset = divmod(address + len(out) - MEASUREMENT_BASE, VALUE_BYTES)
            base = MEASUREMENT_BASE + cell * VALUE_BYTES
            value = self._value_at(base)
            chunk = struct.pack("<d", value)[offset:]
            out += chunk[:n - len(out)]
        return bytes(out)

    def _value_at(self, address: int) -> float:
        image = self.image
        measurements = image.measurements
        k = (address - MEASUREMENT_BASE) // VALUE_BYTES
        if 0 <= k < len(measurements) and address >= MEASUREMENT_BASE:
            return self.rig.measure.hub.latest(measurements[k].name)
        for c in image.characteristics:
            if c.address <= address < c.address + VALUE_BYTES * c.count:
                section, name = c.key.split(".")
                value = getattr(getattr(self.rig.runner.params, section), name)
                return float(value[(address - c.address) // VALUE_BYTES] if c.count > 1 else value)
        raise XcpError(ERR_OUT_OF_RANGE)

    def write(self, address: int, data: bytes, source: str) -> None:
        """Whole float64 values of one characteristic, through the rig's checks."""
        image = self.image
        target = next((c for c in image.characteristics if c.address <= address < c.address + VALUE_BYTES * c.count), None)
        if target is None:
            raise XcpError(ERR_WRITE_PROTECTED if MEASUREMENT_BASE <= address < image.characteristics[0].address
                           else ERR_OUT_OF_RANGE)
        first, misaligned = divmod(address - target.address, VALUE_BYTES)
        count = len(data) // VALUE_BYTES
        if misaligned or len(data) % VALUE_BYTES or first + count > target.count:
            raise XcpError(ERR_OUT_OF_RANGE)
        values = struct.unpack(f"<{count}d", data)
        section, name = target.key.split(".")
        if target.count == 1:
            change = {target.key: values[0]}
        else:  # entries of a table: the whole table, those entries new
            table = list(getattr(getattr(self.rig.runner.params, section), name))
            table[first:first + count] = values
            change = {target.key: table}
        try:
            self.rig.tune(change, source)
        except InputError:
            raise XcpError(ERR_OUT_OF_RANGE) from None

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


def _receive(connection: socket.socket, n: int) -> bytes | None:
    data = bytearray()
    while len(data) < n:
        try:
            part = connection.recv(n - len(data))
        except OSError:
            return None
        if not part:
            return None
        data += part
    return bytes(data)
