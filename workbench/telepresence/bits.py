"""Bit-level coding shared by the avatar package and the emotion stream: CRC-8, zigzag and
order-k Exp-Golomb codes, a bit writer and reader, and :class:`CodecError`."""
from __future__ import annotations

import zlib

import numpy as np

FORMAT_VERSION = 1                    # of the avatar package and of the emotion stream


class CodecError(ValueError):
    """A package, stream header or packet that is malformed, truncated or fails its checksum."""


def crc8(data: bytes) -> int:
    """CRC-8, polynomial x^8 + x^2 + x + 1 (0x07), initial value 0.

    Examples
    --------
    >>> hex(crc8(b"123456789"))
    '0xf4'
    """
    crc = 0
    for b in data:
        crc = _CRC8_TABLE[crc ^ b]
    return crc


def _crc8_table():
    t = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ 0x07) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        t.append(c)
    return t


_CRC8_TABLE = _crc8_table()


def zigzag(v: int) -> int:
    return 2 * v if v >= 0 else -2 * v - 1


def unzigzag(u: int) -> int:
    return u >> 1 if u % 2 == 0 else -((u + 1) >> 1)


def ue_bits(u: int, k: int) -> int:
    """Length of the order-k Exp-Golomb code of u >= 0."""
    return 2 * ((u + (1 << k)).bit_length() - 1) - k + 1


class BitWriter:
    """Bits written most significant first; :meth:`getvalue` pads with zeros to a byte."""

    def __init__(self):
        self._bits: list[str] = []

    def write(self, value: int, n: int) -> None:
        if n:
            self._bits.append(format(value, f"0{n}b"))

    def write_ue(self, u: int, k: int) -> None:
        """Order-k Exp-Golomb: (len - 1 - k) zeros, then u + 2^k in binary."""
        x = u + (1 << k)
        n = x.bit_length()
        self._bits.append("0" * (n - 1 - k) + format(x, "b"))

    def write_se(self, v: int, k: int) -> None:
        self.write_ue(zigzag(v), k)

    def getvalue(self) -> bytes:
        s = "".join(self._bits)
        s += "0" * (-len(s) % 8)
        return int(s, 2).to_bytes(len(s) // 8, "big") if s else b""


class BitReader:
    """Bits of ``data`` read back; :class:`CodecError` naming ``what`` when they run out."""

    def __init__(self, data: bytes, what: str):
        self._s = "".join(format(b, "08b") for b in data)
        self._pos = 0
        self._what = what

    def read(self, n: int) -> int:
        if self._pos + n > len(self._s):
            raise CodecError(f"{self._what}: truncated (needs more than {len(self._s)} bits)")
        v = int(self._s[self._pos:self._pos + n], 2) if n else 0
        self._pos += n
        return v

    def read_ue(self, k: int) -> int:
        z = 0
        while True:
            if self._pos >= len(self._s):
                raise CodecError(f"{self._what}: truncated Exp-Golomb code at bit {self._pos}")
            if self._s[self._pos] == "1":
                break
            z += 1
            self._pos += 1
            if z > 40:
                raise CodecError(f"{self._what}: corrupt Exp-Golomb code (over 40 leading zeros)")
        return self.read(z + k + 1) - (1 << k)

    def read_se(self, k: int) -> int:
        return unzigzag(self.read_ue(k))



def crc32_arrays(*arrays) -> int:
    """CRC-32 of the arrays' bytes, one after the other."""
    crc = 0
    for a in arrays:
        crc = zlib.crc32(np.ascontiguousarray(a).tobytes(), crc)
    return crc & 0xFFFFFFFF
