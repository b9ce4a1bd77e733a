# Copyright 2026 servo_fts developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""PMS bridge wire protocol, version 1.1 (the normative text is docs/serial.md).

One frame on the wire::

    SOF   LEN   TYPE  SEQ   PAYLOAD (LEN bytes)   CRC16 (LE)
    0xA5  u8    u8    u8    ...                   CRC-16/CCITT-FALSE over LEN..PAYLOAD

* All multi-byte fields are little-endian; reals are IEEE-754 float32.
* LEN is the payload length only (0..MAX_PAYLOAD). Every TYPE has a fixed LEN, which the decoder
  checks as soon as the header is in (a frame of unknown TYPE is dropped like garbage), so a
  corrupt LEN cannot stall the stream.
* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor
  (check value of b"123456789" is 0x29B1).
* The host sends requests with an incrementing SEQ; the bridge answers each request with exactly
  one reply carrying the same SEQ. The host drops replies whose SEQ is not the one it waits for.

Units on the wire are the bridge's own electrical terminals, not SI motor quantities: the
command is volts at the bridge's output terminal, the tacho is volts at the bridge's tacho
terminal, the encoder is counts. `servo_fts.hw.serial_backend.SerialBackend` converts to rad/s and to
volts at the PMS input with its calibration (tacho V per 1000 rpm, amplifier gain, offset).
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag

PROTOCOL_MAJOR = 1
PROTOCOL_MINOR = 1
SOF = 0xA5
HEADER_LEN = 4  # SOF, LEN, TYPE, SEQ
CRC_LEN = 2
OVERHEAD = HEADER_LEN + CRC_LEN
MAX_PAYLOAD = 32
NO_ENCODER = -(2**31)  # enc_counts value when the bridge has no encoder


class MsgType(IntEnum):
    # host -> bridge
    HELLO = 0x01  # start a session: bridge disarms (0 V) and answers HELLO_ACK
    HEARTBEAT = 0x02  # keep-alive / read: answered with SAMPLE, output unchanged
    SET_VOLTAGE = 0x03  # set the output (only acted on while ARMED), answered with SAMPLE
    ESTOP = 0x04  # output 0 V now and latch DISARMED (+ESTOP flag), answered with SAMPLE
    ARM = 0x05  # leave DISARMED (clears ESTOP/ESTOP_INPUT/HB_TIMEOUT), answered with SAMPLE;
    #             NAK BAD_VALUE while the bridge's e-stop input is active (button held)
    # bridge -> host
    HELLO_ACK = 0x81
    SAMPLE = 0x82
    NAK = 0xEE


class Status(IntFlag):
    ARMED = 1 << 0  # output follows SET_VOLTAGE; otherwise it is held at 0 V
    ESTOP = 1 << 1  # disarmed by ESTOP or the e-stop input (latched until ARM; HELLO clears it)
    HB_TIMEOUT = 1 << 2  # disarmed by the heartbeat watchdog (latched until ARM)
    CLAMPED = 1 << 3  # the last SET_VOLTAGE was outside +-u_limit and was clamped
    ENCODER = 1 << 4  # enc_counts is valid
    LOCKSTEP = 1 << 5  # emulator only: the plant advances one sample per SET_VOLTAGE
    ADC_OVERRANGE = 1 << 6  # the tacho ADC is at a rail; tacho_v is not trustworthy
    ESTOP_INPUT = 1 << 7  # (v1.1) the bridge's own e-stop input was active: latched until an
    #                       accepted ARM, survives HELLO (an operator stop, not a host one)


class NakCode(IntEnum):
    UNKNOWN_TYPE = 1
    BAD_LENGTH = 2
    VERSION = 3  # HELLO with a different major version
    NO_SESSION = 4  # SET_VOLTAGE/ARM before HELLO
    BAD_VALUE = 5  # non-finite voltage (the output is set to 0 V); ARM while the e-stop input is active


class Capability(IntFlag):
    ENCODER = 1 << 0
    LOCKSTEP = 1 << 1


# ---- CRC -----------------------------------------------------------------------------------

def crc16_ccitt(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """Return the CRC-16/CCITT-FALSE of `data` (poly 0x1021, init 0xFFFF, MSB first, no final xor).

    `binascii.crc_hqx` computes exactly this polynomial, unreflected and without a final xor, in C;
    only the initial value differs by convention, so it is passed in.
    """
    return binascii.crc_hqx(data, crc)


# ---- payloads ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Hello:
    """HELLO (host -> bridge): the host's protocol version."""

    major: int = PROTOCOL_MAJOR
    minor: int = PROTOCOL_MINOR
    _fmt = struct.Struct("<BBH")  # major, minor, reserved (0)

    def pack(self) -> bytes:
        return self._fmt.pack(self.major, self.minor, 0)

    @classmethod
    def unpack(cls, b: bytes) -> Hello:
        major, minor, _ = cls._fmt.unpack(b)
        return cls(major, minor)


@dataclass(frozen=True)
class HelloAck:
    """HELLO_ACK (bridge -> host): what the bridge is and how it behaves."""

    major: int
    minor: int
    capabilities: int  # Capability flags
    heartbeat_timeout_ms: int  # bridge disarms when no valid frame arrives for this long
    sample_period_us: int  # the bridge's ADC / plant sample period
    encoder_cpr: int  # encoder counts per shaft revolution (0 without encoder)
    u_limit_v: float  # |output| limit at the bridge's output terminal, V
    bridge_id: str  # up to 8 ASCII characters
    _fmt = struct.Struct("<BBHHIIf8s")

    def pack(self) -> bytes:
        ident = self.bridge_id.encode("ascii", "replace")[:8].ljust(8, b"\0")
        return self._fmt.pack(self.major, self.minor, self.capabilities, self.heartbeat_timeout_ms,
                              self.sample_period_us, self.encoder_cpr, self.u_limit_v, ident)

    @classmethod
    def unpack(cls, b: bytes) -> HelloAck:
        major, minor, caps, hb, period, cpr, ulim, ident = cls._fmt.unpack(b)
        return cls(major, minor, caps, hb, period, cpr, ulim, ident.rstrip(b"\0").decode("ascii", "replace"))


@dataclass(frozen=True)
class SetVoltage:
    """SET_VOLTAGE (host -> bridge): output voltage at the bridge's terminal, V (float32)."""

    volts: float
    _fmt = struct.Struct("<f")

    def pack(self) -> bytes:
        return self._fmt.pack(self.volts)

    @classmethod
    def unpack(cls, b: bytes) -> SetVoltage:
        return cls(cls._fmt.unpack(b)[0])


@dataclass(frozen=True)
class SampleMsg:
    """SAMPLE (bridge -> host): the latest measurement and the output actually driven."""

    t_us: int  # u32, bridge time of the ADC sample, us (wraps after 2^32 us = 71.6 min)
    tacho_v: float  # f32, tacho voltage at the bridge's tacho terminal, V
    enc_counts: int  # i32, encoder position, counts (NO_ENCODER without encoder)
    u_out_v: float  # f32, voltage the bridge is driving at its output terminal, V
    status: int  # u16, Status flags
    rx_errors: int  # u16, frames the bridge rejected (CRC/length), wraps
    _fmt = struct.Struct("<IfifHH")

    def pack(self) -> bytes:
        return self._fmt.pack(self.t_us & 0xFFFFFFFF, self.tacho_v, self.enc_counts, self.u_out_v,
                              self.status & 0xFFFF, self.rx_errors & 0xFFFF)

    @classmethod
    def unpack(cls, b: bytes) -> SampleMsg:
        return cls(*cls._fmt.unpack(b))


@dataclass(frozen=True)
class Nak:
    """NAK (bridge -> host): a request was refused."""

    code: int  # NakCode
    request_type: int  # TYPE of the refused request
    _fmt = struct.Struct("<BB")

    def pack(self) -> bytes:
        return self._fmt.pack(self.code, self.request_type)

    @classmethod
    def unpack(cls, b: bytes) -> Nak:
        return cls(*cls._fmt.unpack(b))


PAYLOAD_LEN: dict[int, int] = {
    MsgType.HELLO: Hello._fmt.size,
    MsgType.HEARTBEAT: 0,
    MsgType.SET_VOLTAGE: SetVoltage._fmt.size,
    MsgType.ESTOP: 0,
    MsgType.ARM: 0,
    MsgType.HELLO_ACK: HelloAck._fmt.size,
    MsgType.SAMPLE: SampleMsg._fmt.size,
    MsgType.NAK: Nak._fmt.size,
}
assert max(PAYLOAD_LEN.values()) <= MAX_PAYLOAD

_PAYLOAD_CLS = {
    MsgType.HELLO: Hello, MsgType.SET_VOLTAGE: SetVoltage, MsgType.HELLO_ACK: HelloAck,
    MsgType.SAMPLE: SampleMsg, MsgType.NAK: Nak,
}


# ---- frames --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Frame:
    type: int
    seq: int
    payload: bytes = b""

    def message(self):
        """Return the decoded payload object (None for the empty-payload types)."""
        cls = _PAYLOAD_CLS.get(self.type)
        return cls.unpack(self.payload) if cls is not None else None


def encode_frame(msg_type: int, seq: int, payload: bytes = b"") -> bytes:
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds MAX_PAYLOAD={MAX_PAYLOAD}")
    expected = PAYLOAD_LEN.get(msg_type)
    if expected is not None and len(payload) != expected:
        raise ValueError(f"{MsgType(msg_type).name}: payload must be {expected} bytes, got {len(payload)}")
    body = bytes((len(payload), msg_type & 0xFF, seq & 0xFF)) + bytes(payload)
    return bytes((SOF,)) + body + crc16_ccitt(body).to_bytes(2, "little")


def encode(msg_type: int, seq: int, msg=None) -> bytes:
    return encode_frame(msg_type, seq, msg.pack() if msg is not None else b"")


class Decoder:
    """Streaming frame decoder: feed it any chunks of bytes, get whole valid frames back.

    Hunting: bytes before a SOF are discarded (`garbage_bytes`). A header with an unknown TYPE
    or a LEN other than that TYPE's fixed length is rejected at once (`bad_headers`); a
    complete frame with a wrong CRC is rejected (`crc_errors`). After any rejection only the
    SOF byte is dropped and the search resumes at the next byte, so a valid frame that follows
    (or hides inside) garbage is still found. A junk "header" that would swallow a complete,
    valid frame behind it is skipped as soon as that frame is in (no stall waiting for bytes
    that never come). `expire()` drops a partial frame that has waited too long (the stream
    paused mid-frame; `stale_partials`).
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._last_rx = 0.0
        self.frames_ok = 0
        self.crc_errors = 0
        self.bad_headers = 0
        self.garbage_bytes = 0
        self.stale_partials = 0

    @property
    def pending(self) -> int:
        return len(self._buf)

    def reset(self) -> None:
        """Forget any partial frame (counted as garbage)."""
        self.garbage_bytes += len(self._buf)
        self._buf.clear()

    def expire(self, now: float, max_age: float) -> None:
        if self._buf and now - self._last_rx > max_age:
            self.stale_partials += 1
            self.reset()

    def counters(self) -> dict[str, int]:
        return {"frames_ok": self.frames_ok, "crc_errors": self.crc_errors, "bad_headers": self.bad_headers,
                "garbage_bytes": self.garbage_bytes, "stale_partials": self.stale_partials}

    def _complete_frame_after_head(self) -> int:
        """Offset of the first later SOF that starts a complete, CRC-valid frame (0 if none)."""
        buf = self._buf
        i = buf.find(SOF, 1)
        while i > 0 and len(buf) - i >= OVERHEAD:
            length, mtype = buf[i + 1], buf[i + 2]
            total = HEADER_LEN + length + CRC_LEN
            if PAYLOAD_LEN.get(mtype) == length and len(buf) - i >= total:
                crc = buf[i + total - 2] | (buf[i + total - 1] << 8)
                if crc16_ccitt(buf[i + 1:i + total - 2]) == crc:
                    return i
            i = buf.find(SOF, i + 1)
        return 0

    def feed(self, data: bytes | bytearray, now: float = 0.0) -> list[Frame]:
        if data:
            self._buf += data
            self._last_rx = now
        out: list[Frame] = []
        buf = self._buf
        while buf:
            if buf[0] != SOF:
                i = buf.find(SOF)
                n = len(buf) if i < 0 else i
                self.garbage_bytes += n
                del buf[:n]
                continue
            if len(buf) < HEADER_LEN:
                break
            length, mtype = buf[1], buf[2]
            if PAYLOAD_LEN.get(mtype) != length:
                self.bad_headers += 1
                self.garbage_bytes += 1
                del buf[:1]
                continue
            total = HEADER_LEN + length + CRC_LEN
            if len(buf) < total:
                skip = self._complete_frame_after_head()
                if skip:
                    # What looked like a header was junk: a whole valid frame follows inside it.
                    self.bad_headers += 1
                    self.garbage_bytes += skip
                    del buf[:skip]
                    continue
                break
            crc = buf[total - 2] | (buf[total - 1] << 8)
            if crc16_ccitt(buf[1:total - 2]) != crc:
                self.crc_errors += 1
                self.garbage_bytes += 1
                del buf[:1]
                continue
            out.append(Frame(mtype, buf[3], bytes(buf[HEADER_LEN:total - 2])))
            self.frames_ok += 1
            del buf[:total]
        return out
