"""The rig as an XCP slave on TCP and UDP (ASAM MCD-1 XCP 1.x on Ethernet), for CANape, INCA,
ControlDesk or pyXCP with the A2L `shev-dash a2l` writes (`xcp.a2l`, one memory image for both).

A packet is LEN and CTR (little-endian WORDs) and the command (on UDP, one or more to a datagram); a positive answer starts 0xFF,
an error 0xFE and its code. What a master may do, as the API's tokens allow (the port is as
closed as the API, loopback too): after CONNECT every resource is locked; GET_SEED and UNLOCK
with a key derived from a token (`key_of`: HMAC-SHA256 of the seed) open DAQ, which here is
measurement (UPLOAD, SHORT_UPLOAD: the view token or the session token), and CAL/PAG, which is
calibration (DOWNLOAD, SHORT_DOWNLOAD: the session token only: the drive right). A write goes
through the rig's own checks (`Rig.tune`, the same as the dashboard's and the API's): a value out
of range is answered ERR_OUT_OF_RANGE and the car keeps its own; every write is in the change
log as `xcp <peer>`. Polled measurements are the recorder's newest row as the measurement hub
holds it; DAQ lists (dynamic: FREE_DAQ ... START_STOP_SYNCH) run on two events, as the hub reads
their rows (every row, in order; the first ODT with the row's simulated time in microseconds): the
10 ms control event, one per recorded row, and the 1 ms plant event, one per plant step, which
the board records only while a list on it runs (`Hub.listen_steps`) and which carries the
catalogue's signals (a list holding another is refused when started). A master that reads too
slowly loses packets, counted, rather than holding the hub up.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import math
import queue
import secrets
import socket
import socketserver
import struct
import threading
from dataclasses import dataclass, field

import numpy as np

from sim_core.errors import InputError

from ..mc.tunables import value_of
from .a2l import CONTROL_EVENT, EVENTS, MEASUREMENT_BASE, PLANT_EVENT, VALUE_BYTES, memory_image

MAX_CTO, MAX_DTO = 248, 1024
CAL_PAG, DAQ = 0x01, 0x04
ID_ADDRESS = 0xFFFF_0000  # where GET_ID puts the A2L's name for the master's UPLOAD
A2L_NAME = b"shev_dash"
SEED_BYTES = 16
ERR_CMD_SYNCH, ERR_CMD_UNKNOWN, ERR_CMD_SYNTAX, ERR_OUT_OF_RANGE = 0x00, 0x20, 0x21, 0x22
ERR_WRITE_PROTECTED, ERR_ACCESS_LOCKED, ERR_SEQUENCE = 0x23, 0x25, 0x29
ERR_DAQ_CONFIG, ERR_MEMORY_OVERFLOW = 0x2B, 0x30
EVENT_NAME_ADDRESS = 0xFFFF_1000  # where GET_DAQ_EVENT_INFO puts an event's name (64 bytes each)
MAX_DAQ_LISTS, MAX_ODTS, MAX_ENTRIES = 16, 32, 64
TIMESTAMP_MODE = 0x04 | 0x08 | (3 << 4)  # a DWORD, always sent, in microseconds (of the simulated clock)
DTO_QUEUE = 4096  # DAQ packets waiting for a master that reads slowly; beyond, they are counted lost
MAX_UDP_PEERS = 16


class XcpError(Exception):
    def __init__(self, code: int):
        super().__init__(code)
        self.code = code


def key_of(token: str, resource: int, seed: bytes) -> bytes:
    """The key that unlocks `resource` for the holder of `token` (a master's seed-and-key function)."""
    return hmac.new(token.encode(), bytes([resource]) + seed, hashlib.sha256).digest()[:16]


@dataclass
class DaqList:
    odts: list = field(default_factory=list)  # each ODT a list of (address, size) entries
    event: int = CONTROL_EVENT
    mode: int = 0
    prescaler: int = 1
    selected: bool = False
    running: bool = False
    first_pid: int = 0
    seen: int = 0  # events since the start, for the prescaler


class Link:
    """One master's way back, a TCP connection or a UDP peer (`transmit` sends one frame):
    every packet the slave sends, answers and DAQ packets alike, numbered in one counter; DAQ
    packets go through a queue of their own, so the measurement hub that makes them never waits
    for the network (those beyond DTO_QUEUE are counted lost)."""

    def __init__(self, transmit):
        self.transmit = transmit
        self._lock = threading.Lock()
        self._counter = 0
        self.dtos: queue.Queue = queue.Queue(DTO_QUEUE)
        self.lost_dtos = 0
        self._sender = threading.Thread(target=self._send_dtos, name="shev-xcp-daq", daemon=True)
        self._sender.start()

    def send(self, packet: bytes) -> None:
        with self._lock:
            self.transmit(struct.pack("<HH", len(packet), self._counter & 0xFFFF) + packet)
            self._counter += 1

    def queue_dto(self, packet: bytes) -> None:
        try:
            self.dtos.put_nowait(packet)
        except queue.Full:
            self.lost_dtos += 1

    def _send_dtos(self) -> None:
        while True:
            packet = self.dtos.get()
            if packet is None:
                return
            try:
                self.send(packet)
            except OSError:
                return

    def close(self) -> None:
        with contextlib.suppress(queue.Full):
            self.dtos.put_nowait(None)


class Session:
    """One master's connection: its state and its answers to each command."""

    def __init__(self, slave: XcpSlave, peer: str, link: Link):
        self.slave, self.peer, self.link = slave, peer, link
        self.connected = False
        self.locked = CAL_PAG | DAQ
        self.mta = 0
        self.seeds: dict[int, bytes] = {}
        self.daq: list[DaqList] = []
        self.daq_ptr: tuple[int, int, int] | None = None
        self._listening: set[int] = set()  # the events whose rows this session is handed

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
        self.end()
        return b""

    def end(self) -> None:
        """Disconnected: every resource locked again and every DAQ list stopped and freed."""
        self.connected, self.locked = False, CAL_PAG | DAQ
        self._free_daq(b"")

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
            self.end()  # a wrong key ends the session, as the standard has it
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
        if EVENT_NAME_ADDRESS <= address < EVENT_NAME_ADDRESS + 64 * len(EVENTS):
            k, at = divmod(address - EVENT_NAME_ADDRESS, 64)
            return EVENTS[k][0].encode()[at:at + n].ljust(n, b"\x00")
        if self.locked & DAQ:
            raise XcpError(ERR_ACCESS_LOCKED)
        return self.slave.read(address, n)

    def _write(self, address: int, data: bytes) -> None:
        if self.locked & CAL_PAG:
            raise XcpError(ERR_ACCESS_LOCKED)
        self.slave.write(address, data, f"xcp {self.peer}")


    # ----- DAQ: dynamic lists on the control and the plant event -----------------------------

    def _need_daq(self) -> None:
        if self.locked & DAQ:
            raise XcpError(ERR_ACCESS_LOCKED)

    def _daq_processor_info(self, packet: bytes) -> bytes:
        # dynamic lists, a prescaler, timestamps; absolute ODT numbers as PIDs
        return struct.pack("<BHHBB", 0x01 | 0x02 | 0x10, MAX_DAQ_LISTS, len(EVENTS), 0, 0x00)

    def _daq_resolution_info(self, packet: bytes) -> bytes:
        return struct.pack("<BBBBBH", 1, MAX_CTO, 1, 0, TIMESTAMP_MODE, 1)

    def _daq_event_info(self, packet: bytes) -> bytes:
        event = struct.unpack_from("<H", packet, 2)[0]
        if event >= len(EVENTS):
            raise XcpError(ERR_OUT_OF_RANGE)
        name, _, cycle, unit = EVENTS[event]
        self.mta = EVENT_NAME_ADDRESS + 64 * event
        return struct.pack("<BBBBBB", 0x04, 0xFF, len(name.encode()), cycle, unit, 0)

    def _daq_clock(self, packet: bytes) -> bytes:
        return struct.pack("<BBBI", 0, 0, 0, _timestamp(self.slave.rig.measure.hub.latest("time_s")))

    def _free_daq(self, packet: bytes) -> bytes:
        self.daq, self.daq_ptr = [], None
        self._listen()
        return b""

    def _alloc_daq(self, packet: bytes) -> bytes:
        self._need_daq()
        count = struct.unpack_from("<H", packet, 2)[0]
        if self.daq or count > MAX_DAQ_LISTS:
            raise XcpError(ERR_SEQUENCE if self.daq else ERR_MEMORY_OVERFLOW)
        self.daq = [DaqList() for _ in range(count)]
        return b""

    def _list(self, number: int) -> DaqList:
        if number >= len(self.daq):
            raise XcpError(ERR_OUT_OF_RANGE)
        return self.daq[number]

    def _alloc_odt(self, packet: bytes) -> bytes:
        daq, count = struct.unpack_from("<HB", packet, 2)
        daq_list = self._list(daq)
        if daq_list.odts or count > MAX_ODTS:
            raise XcpError(ERR_SEQUENCE if daq_list.odts else ERR_MEMORY_OVERFLOW)
        daq_list.odts = [[] for _ in range(count)]
        pid = 0
        for each in self.daq:  # absolute ODT numbers: each list's first follows the lists before it
            each.first_pid, pid = pid, pid + len(each.odts)
        if pid > 0xFC:
            raise XcpError(ERR_MEMORY_OVERFLOW)
        return b""

    def _alloc_odt_entry(self, packet: bytes) -> bytes:
        daq, odt, count = struct.unpack_from("<HBB", packet, 2)
        odts = self._list(daq).odts
        if odt >= len(odts) or count > MAX_ENTRIES:
            raise XcpError(ERR_OUT_OF_RANGE)
        odts[odt] = [(0, 0)] * count
        return b""

    def _set_daq_ptr(self, packet: bytes) -> bytes:
        daq, odt, entry = struct.unpack_from("<HBB", packet, 2)
        odts = self._list(daq).odts
        if odt >= len(odts) or entry >= len(odts[odt]):
            raise XcpError(ERR_OUT_OF_RANGE)
        self.daq_ptr = (daq, odt, entry)
        return b""

    def _write_daq(self, packet: bytes) -> bytes:
        bit_offset, size, _, address = struct.unpack_from("<BBBI", packet, 1)
        if self.daq_ptr is None:
            raise XcpError(ERR_SEQUENCE)
        daq, odt, entry = self.daq_ptr
        entries = self.daq[daq].odts[odt]
        if bit_offset != 0xFF or not 0 < size <= MAX_CTO or entry >= len(entries):
            raise XcpError(ERR_OUT_OF_RANGE)
        self.slave.value_bytes({}, 0, address, size)  # an address the image has: else refused now, not at each event
        entries[entry] = (address, size)
        self.daq_ptr = (daq, odt, entry + 1)
        if sum(s for _, s in entries if s) + 1 + 4 > MAX_DTO:
            raise XcpError(ERR_DAQ_CONFIG)
        return b""

    def _set_daq_list_mode(self, packet: bytes) -> bytes:
        mode, daq, event, prescaler, _ = struct.unpack_from("<BHHBB", packet, 1)
        if event >= len(EVENTS) or prescaler == 0:
            raise XcpError(ERR_OUT_OF_RANGE)
        daq_list = self._list(daq)
        daq_list.mode, daq_list.event, daq_list.prescaler = mode, event, prescaler
        return b""

    def _start_stop_daq_list(self, packet: bytes) -> bytes:
        mode, daq = struct.unpack_from("<BH", packet, 1)
        daq_list = self._list(daq)
        if mode in (1, 2) and daq_list.event == PLANT_EVENT:
            self._check_plant_list(daq_list)
        if mode == 0:
            daq_list.running = daq_list.selected = False
        elif mode == 1:
            daq_list.running, daq_list.seen = True, 0
        elif mode == 2:
            daq_list.selected = True
        else:
            raise XcpError(ERR_OUT_OF_RANGE)
        self._listen()
        return bytes([daq_list.first_pid])

    def _check_plant_list(self, daq_list: DaqList) -> None:
        """A list on the plant event measures only what every plant step records."""
        for entries in daq_list.odts:
            for address, size in entries:
                if size and not self.slave.on_plant_event(address, size):
                    raise XcpError(ERR_DAQ_CONFIG)

    def _start_stop_synch(self, packet: bytes) -> bytes:
        mode = packet[1]
        for daq_list in self.daq:
            if mode == 0:
                daq_list.running = False
            elif mode == 1 and daq_list.selected:
                daq_list.running, daq_list.selected, daq_list.seen = True, False, 0
            elif mode == 2 and daq_list.selected:
                daq_list.running = daq_list.selected = False
        if mode > 2:
            raise XcpError(ERR_OUT_OF_RANGE)
        self._listen()
        return b""

    def _listen(self) -> None:
        """Be handed the rows of each event a running list is on, and of no other."""
        hub = self.slave.rig.measure.hub
        wanted = {d.event for d in self.daq if d.running}
        for event in wanted ^ self._listening:
            if event == CONTROL_EVENT:
                (hub.listeners.add if event in wanted else hub.listeners.discard)(self.rows_read)
            else:
                (hub.listen_steps if event in wanted else hub.unlisten_steps)(self.steps_read)
        self._listening = wanted

    def rows_read(self, first: int, columns: dict) -> None:
        """The measurement hub read recorded rows (each a 10 ms control event)."""
        self._send_event(CONTROL_EVENT, columns)

    def steps_read(self, first: int, columns: dict) -> None:
        """The measurement hub read plant steps (each a 1 ms plant event)."""
        self._send_event(PLANT_EVENT, columns)

    def _send_event(self, event: int, columns: dict) -> None:
        """Each running list of `event`: its ODTs for each row its prescaler picks, the first
        with the row's simulated time; in row order across the lists."""
        times = columns["time_s"]
        count = len(times)
        planned = []
        for daq_list in (d for d in self.daq if d.running and d.event == event):
            picked = [row for row in range(count) if (daq_list.seen + row) % daq_list.prescaler == 0]
            daq_list.seen += count
            odts = [self.slave.odt_rows(entries, columns, picked) for entries in daq_list.odts]
            planned.append((daq_list, dict(zip(picked, zip(*odts)))))
        for row in range(count):
            for daq_list, odts in planned:
                if row not in odts:
                    continue
                stamp = struct.pack("<I", _timestamp(times[row])) if daq_list.mode & 0x10 else b""
                for k, data in enumerate(odts[row]):
                    self.link.queue_dto(bytes([daq_list.first_pid + k]) + (stamp if k == 0 else b"") + data)

    COMMANDS = {0xFE: _disconnect, 0xFD: _status, 0xFC: _synch, 0xFB: _comm_mode_info, 0xFA: _get_id,
                0xF8: _get_seed, 0xF7: _unlock, 0xF6: _set_mta, 0xF5: _upload, 0xF4: _short_upload,
                0xF0: _download, 0xED: _short_download, 0xDA: _daq_processor_info, 0xD9: _daq_resolution_info,
                0xD7: _daq_event_info, 0xDC: _daq_clock, 0xD6: _free_daq, 0xD5: _alloc_daq, 0xD4: _alloc_odt,
                0xD3: _alloc_odt_entry, 0xE2: _set_daq_ptr, 0xE1: _write_daq, 0xE0: _set_daq_list_mode,
                0xDE: _start_stop_daq_list, 0xDD: _start_stop_synch}


class XcpSlave:
    """The XCP on TCP server of a rig (`service.rig.Rig`), on `host`:`port` (0: any free port),
    its masters let in as `policy` (`access.AccessPolicy`) lets the API's clients in."""

    def __init__(self, rig, policy, host: str = "127.0.0.1", port: int = 0, udp_port: int | None = None):
        """`udp_port`: also XCP on UDP at that port (0: any free one; None: TCP only)."""
        self.rig, self.policy = rig, policy
        self._image = None
        self.masters = 0  # connected now
        self.lost_dtos = 0  # DAQ packets that found a master's queue full, over every connection that ended
        self._count_lock = threading.Lock()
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
        self.udp = None
        if udp_port is not None:
            self.udp = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
            self.udp.bind((host, udp_port))
            self.udp_port = self.udp.getsockname()[1]
            self.udp_sessions: dict = {}
            threading.Thread(target=self._serve_udp, name="shev-xcp-udp", daemon=True).start()

    @property
    def image(self):
        """The memory image of the car as it is now (a vehicle loaded since may have other
        tables), made again only when the parameters changed."""
        return self._current()[1]

    def _current(self) -> tuple:
        """(parameters, their memory image, measurement name by address)."""
        params = self.rig.runner.params
        if self._image is None or self._image[0] is not params:
            image = memory_image(params)
            self._image = (params, image, {m.address: m.name for m in image.measurements})
        return self._image

    def tokens_for(self, resource: int) -> tuple[str, ...]:
        """The tokens whose key opens `resource`: calibration the session token's, measurement either."""
        if resource == CAL_PAG:
            return (self.policy.token,)
        return tuple(t for t in (self.policy.token, self.policy.view_token) if t)

    def serve_master(self, connection: socket.socket, peer: str) -> None:
        connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        link = Link(connection.sendall)
        session = Session(self, peer, link)
        with self._count_lock:
            self.masters += 1
        try:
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
                        link.send(answer)
        except OSError:
            return
        finally:
            session.end()
            link.close()
            with self._count_lock:
                self.masters -= 1
                self.lost_dtos += link.lost_dtos

    def _serve_udp(self) -> None:
        """XCP on UDP: each datagram one or more packets (LEN, CTR, packet), a session per peer
        (at most MAX_UDP_PEERS: a new peer beyond them is not answered)."""
        while True:
            try:
                datagram, peer = self.udp.recvfrom(65535)
            except OSError:
                return
            held = self.udp_sessions.get(peer)
            if held is None:
                if len(self.udp_sessions) >= MAX_UDP_PEERS:
                    self._forget_ended_udp_peers()
                    if len(self.udp_sessions) >= MAX_UDP_PEERS:
                        continue
                link = Link(lambda frame, peer=peer: self.udp.sendto(frame, peer))
                held = self.udp_sessions[peer] = (Session(self, f"{peer[0]}:{peer[1]} (udp)", link), link)
            session, link = held
            at = 0
            while at + 4 <= len(datagram):
                length, _ = struct.unpack_from("<HH", datagram, at)
                packet = datagram[at + 4:at + 4 + length]
                if not 0 < length <= MAX_CTO or len(packet) != length:
                    break
                at += 4 + length
                answer = session.answer(packet)
                if answer is not None:
                    with contextlib.suppress(OSError):
                        link.send(answer)

    def _forget_ended_udp_peers(self) -> None:
        for peer, (session, link) in list(self.udp_sessions.items()):
            if not session.connected:
                session.end()
                link.close()
                del self.udp_sessions[peer]

    def on_plant_event(self, address: int, size: int) -> bool:
        """Whether the bytes [address, address + size) are of signals every plant step records."""
        recorded = set(self.rig.runner.step_columns)
        names = self._current()[2]
        first = MEASUREMENT_BASE + (address - MEASUREMENT_BASE) // VALUE_BYTES * VALUE_BYTES
        return all(names.get(cell) in recorded for cell in range(first, address + size, VALUE_BYTES))

    def odt_rows(self, entries: list, columns: dict, rows: list[int]) -> list[bytes]:
        """The bytes of one ODT's entries for each of `rows` of `columns`: whole signals (an
        entry of one aligned float64 the rows hold) taken for every row at once, anything else
        value by value."""
        names = self._current()[2]
        whole = [names.get(address) if size == VALUE_BYTES else None for address, size in entries]
        if all(name in columns for name in whole):
            table = np.empty((len(rows), len(whole)), "<f8")
            for k, name in enumerate(whole):
                table[:, k] = columns[name][rows]
            return [values.tobytes() for values in table]
        return [b"".join(self.value_bytes(columns, row, address, size) for address, size in entries) for row in rows]

    def read(self, address: int, n: int) -> bytes:
        """`n` bytes of the memory image from `address`, as they are now."""
        return self.value_bytes(None, 0, address, n)

    def value_bytes(self, columns: dict | None, row: int, address: int, size: int) -> bytes:
        """`size` bytes of the memory image from `address` (float64, little endian): a
        measurement's value in `row` of `columns` (None: the recorder's newest row), a
        characteristic's the car's now."""
        out = bytearray()
        while len(out) < size:
            cell, offset = divmod(address + len(out) - MEASUREMENT_BASE, VALUE_BYTES)
            value = self._value_at(MEASUREMENT_BASE + cell * VALUE_BYTES, columns, row)
            out += struct.pack("<d", value)[offset:][:size - len(out)]
        return bytes(out)

    def _value_at(self, address: int, columns: dict | None, row: int) -> float:
        _, image, names = self._current()
        name = names.get(address)
        if name is not None:
            if columns is not None and name in columns:
                return float(columns[name][row])
            return self.rig.measure.hub.latest(name) if columns is None else math.nan
        for c in image.characteristics:
            if c.address <= address < c.address + VALUE_BYTES * c.count:
                entry = f"[{(address - c.address) // VALUE_BYTES}]" if c.count > 1 else ""
                return value_of(self.rig.runner.params, c.key + entry)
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
        if self.udp is not None:
            self.udp.close()
            for session, link in list(self.udp_sessions.values()):
                session.end()
                link.close()
                self.lost_dtos += link.lost_dtos


def _timestamp(time_s: float) -> int:
    """A DAQ timestamp: the simulated time in microseconds, as a DWORD (it wraps after 71 minutes)."""
    return 0 if not math.isfinite(time_s) else int(round(time_s * 1e6)) & 0xFFFF_FFFF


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
