"""The Unitree datagram CRC: CRC-32/MPEG-2 fed 32-bit little-endian words, MSB first.

Parameters: polynomial 0x04C11DB7, init 0xFFFFFFFF, no reflection, no final xor (the STM32
hardware CRC convention). Only whole words are fed; the caller chooses how many.
"""

from __future__ import annotations

import array
import struct
import sys
import zlib

POLY = 0x04C11DB7
INIT = 0xFFFFFFFF

# Reverses the bits of every byte; used to drive zlib's reflected CRC-32 with the
# non-reflected MPEG-2 convention.
_BIT_REVERSE = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))


# The array type code of a 4-byte unsigned integer on this platform.
_U32_CODE = next(code for code in ("I", "L") if array.array(code).itemsize == 4)


def crc32_words_reference(words: list[int] | tuple[int, ...]) -> int:
    """Bit-by-bit definition, for checking the fast path; words are u32 values."""
    crc = INIT
    for word in words:
        for bit in range(31, -1, -1):
            top = (crc >> 31) & 1
            crc = (crc << 1) & 0xFFFFFFFF
            if top ^ ((word >> bit) & 1):
                crc ^= POLY
    return crc


def _bit_reverse32(x: int) -> int:
    r = _BIT_REVERSE
    return (r[x & 0xFF] << 24) | (r[(x >> 8) & 0xFF] << 16) | (r[(x >> 16) & 0xFF] << 8) | r[x >> 24]


def crc32_words(data: bytes | bytearray | memoryview, n_words: int) -> int:
    """CRC of the first `n_words` little-endian u32 words of `data`.

    Fast path: MSB-first over LE words is MSB-first over the byte stream with every 4-byte
    group reversed; bit-reversing each byte turns that into zlib's LSB-first CRC-32 (same
    polynomial, reflected), whose register is the bit-reverse of ours. zlib applies a final
    xor of 0xFFFFFFFF, which is undone here.
    """
    n_bytes = 4 * n_words
    if n_words < 0 or n_bytes > len(data):
        raise ValueError(f"CRC over {n_words} words needs {n_bytes} bytes, datagram has {len(data)}")
    if n_words == 0:
        return INIT
    words = array.array(_U32_CODE)
    words.frombytes(bytes(data[:n_bytes]))
    if sys.byteorder == "little":
        words.byteswap()
    swapped = words.tobytes()
    reflected = zlib.crc32(swapped.translate(_BIT_REVERSE)) ^ 0xFFFFFFFF
    return _bit_reverse32(reflected)


def crc_words_of(data: bytes) -> tuple[int, ...]:
    """The little-endian u32 words of `data` (length a multiple of 4)."""
    return struct.unpack(f"<{len(data) // 4}I", data[: 4 * (len(data) // 4)])
