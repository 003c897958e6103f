"""Lossless depth codecs: what /camera/depth/compressed can hold, and their decoders.

- ``rvl``: RVL (A. D. Wilson, "Fast lossless depth image compression", ISS 2017): runs of zero pixels and
  of non-zero pixels, each non-zero pixel as the zigzag delta to the previous non-zero pixel, every
  number as a variable-length code of 4-bit nibbles (3 data bits + a continuation bit, low bits first),
  nibbles packed high-nibble-first. Hand-written (numba) because no maintained Python package offers a
  depth-specific codec this cheap; it is the default (docs/FORMAT.md has the measurements). The
  encoder is a vectorised code pass plus a quad-at-a-time bit-accumulator walk (see "RVL encoder"
  below); its bytes are exactly those of the plain algorithm.
  Stream layout: the nibble stream only; width/height travel in the message.
- ``delta-zstd``: zigzag delta to the left neighbour (row-major), the uint16 residuals split into a
  low-byte plane then a high-byte plane, zstd level 1. Better ratio, about twice the CPU.
- ``raw``: no codec; the image goes to foxglove.RawImage (Foxglove shows it as is).

``DepthEncoder`` (``encode``, ``encode_view``, ``encode_field``), ``encode_depth`` and ``decode_depth``
are the entry points (plus ``preview_mm`` for the preview channel); every codec the writer can write,
the reader can read.
"""

from __future__ import annotations

import functools
import logging
import time

import numpy as np
import zstandard

from bighand_capture.jit import njit_cached

log = logging.getLogger(__name__)


_njit = njit_cached  # compiled kernels are cached on disk; see bighand_capture.jit


CODECS = ("rvl", "delta-zstd", "raw")
DEFAULT_CODEC = "rvl"
# The largest depth frame a reader decodes (FORMAT.md "Limits"): 16 Mpx, 32 MiB of uint16, 18x the
# largest depth camera's (1280x720). A frame declaring more is refused before its image is allocated.
MAX_DEPTH_PIXELS = 4096 * 4096


class DepthCodecError(ValueError):
    """A compressed depth payload cannot be decoded (corrupt, or of another size or codec)."""


# ------------------------------------------------------------------------------------------ RVL encoder
# Two passes, no per-frame allocation (DepthEncoder keeps the scratch arrays):
#   1. _rvl_codes (branch-free, vectorised by the compiler): for every pixel the RVL code of its zigzag
#      delta to the left neighbour as it will sit in an LSB-first bit stream (first nibble in the low
#      bits: (u & 7) | cont << 3 | ((u >> 3) & 7) << 4 | ...) and its length in bits (4..16), or 0x80
#      in the length byte when the code needs more than 4 nibbles (the slow path);
#      Pixels that need more (long codes, zero pixels, run starts) are flagged there too;
#   1b. _rvl_pairs (vectorised): the codes of pixels 2m, 2m+1 concatenated, lengths summed;
#   2. _rvl_pack: walks the image four pixels at a time (one uint64 of pixels, one uint64 of pair codes,
#      one uint16 of pair lengths): a quad with no flagged pixel is concatenated into one code and
#      appended to a 64-bit accumulator with no data-dependent branch per pixel; an all-zero quad is
#      skipped; any other quad goes pixel by pixel (_rvl_special: run headers, long codes).
# The LSB-first stream has each byte's two nibbles swapped relative to RVL's high-nibble-first layout;
# one vectorised pass (_swap_nibbles) fixes that, so the bytes are exactly the rvl format (the
# decoder is unchanged and a test compares with a straightforward reference encoder).


@_njit(inline="always")
def _acc_append(
    acc: np.uint64, nbits: np.uint64, code: np.uint64, bits: np.uint64
) -> tuple[np.uint64, np.uint64, np.uint32, np.uint64]:
    """Append ``bits`` (<= 32) bits of ``code`` to ``acc`` holding ``nbits`` (< 32) bits, LSB first.

    Returns (acc, nbits, word, advance): the caller stores ``word`` at its output index and adds
    ``advance`` (0 or 1) to the index: an unconditional store instead of an unpredictable branch.
    No array argument on purpose: numba reference-counts arrays passed to helpers, even inlined ones,
    which cost more than the append itself in the hot loop.
    """
    acc |= code << nbits
    nbits += bits
    word = np.uint32(acc & np.uint64(0xFFFFFFFF))
    advance = nbits >> np.uint64(5)
    acc >>= advance << np.uint64(5)
    nbits &= np.uint64(31)
    return acc, nbits, word, advance


@_njit(inline="always")
def _append_vle(
    out: np.ndarray, acc: np.uint64, nbits: np.uint64, wi: np.uint64, u: np.uint64
) -> tuple[np.uint64, np.uint64, np.uint64]:
    """One RVL number of any size, nibble by nibble (run headers and long codes only: not hot)."""
    while True:
        x = u & np.uint64(7)
        u >>= np.uint64(3)
        if u:
            x |= np.uint64(8)
        acc, nbits, word, advance = _acc_append(acc, nbits, x, np.uint64(4))
        out[wi] = word
        wi += advance
        if u == 0:
            return acc, nbits, wi


@_njit(inline="always")
def _zigzag(d: np.int32) -> np.uint64:
    return np.uint64(np.uint32((d << 1) ^ (d >> 31)))


@_njit(boundscheck=False)
def _rvl_codes(flat: np.ndarray, codes: np.ndarray, bits: np.ndarray) -> None:
    """Pass 1: per pixel, its LSB-first RVL code (uint16) and length in bits (uint8), with 0x80 set
    for the pixels pass 2 must code one by one: more than 4 nibbles, a zero pixel, or a run start.

    All arithmetic in uint16 (explicitly typed: numba would widen to int64 and the compiler would
    fit 4 pixels per vector instead of 16; measured 2.4x faster). The delta wraps mod 2**16, which
    gives the exact zigzag code whenever both pixels are < 32768; otherwise a wrapped delta can look
    small, so such pixels are sent to the slow path, which codes the true delta. Unsigned indices:
    no wraparound checks, so the loop vectorises.
    """
    n = np.uint64(flat.size)
    one = np.uint64(1)
    h = np.uint16
    for p in range(one, n):
        a = flat[p]
        b = flat[p - one]
        d = h(a - b)
        neg = h(h(0) - h(d >> h(15)))  # 0xFFFF when d, as int16, is negative
        u = h(h(d << h(1)) ^ neg)  # zigzag
        big = h(a > h(32767)) | h(b > h(32767))
        c1 = h(u >= h(8))
        c2 = h(u >= h(64))
        c3 = h(u >= h(512))
        # slow path too: a zero pixel, or one after a zero (a run starts: pass 2 writes its header)
        slow = h(u >= h(4096)) | big | h(a == h(0)) | h(b == h(0))
        codes[p] = h(
            h(u & h(7))
            | h(h(u & h(0x38)) << h(1))
            | h(h(u & h(0x1C0)) << h(2))
            | h(h(u & h(0xE00)) << h(3))
            | h(c1 << h(3))
            | h(c2 << h(7))
            | h(c3 << h(11))
        )
        bits[p] = np.uint8(h(h(4) + h(h(c1 + c2 + c3) << h(2))) | h(slow << h(7)))
    if n:
        codes[0] = 0
        bits[0] = 0x80  # the first pixel always goes the slow way (it may start a run)


@_njit(boundscheck=False)
def _rvl_pairs(
    codes32: np.ndarray, bits16: np.ndarray, pcodes: np.ndarray, pbits: np.ndarray
) -> None:
    """Pass 1b: pixels 2m and 2m+1 concatenated: their code (<= 32 bits) and length, 0x80 when
    either is flagged (vectorised, uint32 arithmetic typed for the same reason as pass 1)."""
    u = np.uint32
    for m in range(np.uint64(codes32.size)):
        w = codes32[m]
        b = u(bits16[m])
        b0 = u(b & u(0x1F))
        pcodes[m] = u(u(w & u(0xFFFF)) | u(u(w >> u(16)) << b0))
        pbits[m] = np.uint8(
            u(b0 + u(u(b >> u(8)) & u(0x1F))) | u(u(b | u(b >> u(8))) & u(0x80))
        )


@_njit(boundscheck=False, inline="never")
def _rvl_special(
    flat: np.ndarray,
    flat64: np.ndarray,
    p0: np.uint64,
    pend: np.uint64,
    out: np.ndarray,
    acc: np.uint64,
    nbits: np.uint64,
    wi: np.uint64,
    run_end: np.uint64,
) -> tuple[np.uint64, np.uint64, np.uint64, np.uint64]:
    """Pixels ``p0..pend`` one by one: a non-zero pixel after a zero one (or at 0) starts a run and
    emits {zero-run length, non-zero-run length, delta to the previous run's last pixel}; others emit
    their delta to the left neighbour. ``run_end`` is where the last started run ends."""
    one = np.uint64(1)
    four = np.uint64(4)
    n = np.uint64(flat.size)
    p = p0
    while p < pend:
        v = flat[p]
        if v != 0:
            if p == 0 or flat[p - one] == 0:
                prev_nz = np.int32(flat[run_end - one]) if run_end > 0 else np.int32(0)
                # the run's end: pixel by pixel to a 4-pixel boundary, then 4 at a time (a uint64
                # has a zero uint16 lane iff (x - 0x0001..) & ~x & 0x8000.. is non-zero)
                k = p + one
                while k < n and (k & np.uint64(3)) and flat[k] != 0:
                    k += one
                if k < n and flat[k] != 0:
                    w = k // four
                    nw = np.uint64(flat64.size)
                    lo1 = np.uint64(0x0001000100010001)
                    hi1 = np.uint64(0x8000800080008000)
                    while (
                        w + four <= nw
                    ):  # 16 pixels per test (runs are long: ~500 px here)
                        x0 = flat64[w]
                        x1 = flat64[w + one]
                        x2 = flat64[w + np.uint64(2)]
                        x3 = flat64[w + np.uint64(3)]
                        if (
                            ((x0 - lo1) & ~x0)
                            | ((x1 - lo1) & ~x1)
                            | ((x2 - lo1) & ~x2)
                            | ((x3 - lo1) & ~x3)
                        ) & hi1:
                            break
                        w += four
                    while w < nw:
                        x = flat64[w]
                        if (
                            (x - np.uint64(0x0001000100010001))
                            & ~x
                            & np.uint64(0x8000800080008000)
                        ):
                            break
                        w += one
                    k = w * four
                    while k < n and flat[k] != 0:
                        k += one
                acc, nbits, wi = _append_vle(out, acc, nbits, wi, p - run_end)
                acc, nbits, wi = _append_vle(out, acc, nbits, wi, k - p)
                acc, nbits, wi = _append_vle(
                    out, acc, nbits, wi, _zigzag(np.int32(v) - prev_nz)
                )
                run_end = k
            else:
                acc, nbits, wi = _append_vle(
                    out, acc, nbits, wi, _zigzag(np.int32(v) - np.int32(flat[p - one]))
                )
        p += one
    return acc, nbits, wi, run_end


@_njit(boundscheck=False)
def _rvl_pack(
    flat: np.ndarray,
    flat64: np.ndarray,
    pcodes64: np.ndarray,
    pbits16: np.ndarray,
    out: np.ndarray,
) -> np.uint64:
    """Pass 2: the RVL stream (LSB-first, see above) into ``out`` (uint32 words); returns its bytes.

    ``flat64`` is the first ``4 * (n // 4)`` pixels four at a time; ``pcodes64``/``pbits16`` the
    pair codes and lengths of pass 1b, two pairs (one quad) at a time.
    """
    one = np.uint64(1)
    four = np.uint64(4)
    m8 = np.uint64(0xFF)
    m32 = np.uint64(0xFFFFFFFF)
    n = np.uint64(flat.size)
    nq = np.uint64(flat64.size)
    acc = np.uint64(0)
    nbits = np.uint64(0)
    wi = np.uint64(0)
    run_end = np.uint64(0)
    m = np.uint64(0)
    while m < nq:
        if (
            flat64[m] == 0
        ):  # four zero pixels: nothing to write (their run is counted at its end)
            m += one
            continue
        x = np.uint64(pbits16[m])
        if x & np.uint64(0x8080):
            acc, nbits, wi, run_end = _rvl_special(
                flat, flat64, m * four, m * four + four, out, acc, nbits, wi, run_end
            )
        else:
            c = pcodes64[m]
            b0 = x & m8
            total = b0 + (x >> np.uint64(8))
            if total <= np.uint64(32):
                acc, nbits, word, advance = _acc_append(
                    acc, nbits, (c & m32) | ((c >> np.uint64(32)) << b0), total
                )
                out[wi] = word
                wi += advance
            else:
                acc, nbits, word, advance = _acc_append(acc, nbits, c & m32, b0)
                out[wi] = word
                wi += advance
                acc, nbits, word, advance = _acc_append(
                    acc, nbits, c >> np.uint64(32), total - b0
                )
                out[wi] = word
                wi += advance
        m += one
    if nq * four < n:
        acc, nbits, wi, run_end = _rvl_special(
            flat, flat64, nq * four, n, out, acc, nbits, wi, run_end
        )
    if run_end < n:  # trailing zeros: {zeros, 0 non-zero}
        acc, nbits, wi = _append_vle(out, acc, nbits, wi, n - run_end)
        acc, nbits, wi = _append_vle(out, acc, nbits, wi, np.uint64(0))
    nbytes = wi * four
    if nbits:
        out[wi] = np.uint32(acc & np.uint64(0xFFFFFFFF))
        nbytes += (nbits + np.uint64(7)) // np.uint64(8)
    return nbytes


@_njit(boundscheck=False)
def _swap_nibbles(data: np.ndarray, nbytes: np.uint64) -> None:
    """LSB-first nibble stream -> RVL's high-nibble-first bytes (the odd last nibble, and its zero
    padding, land where RVL puts them)."""
    for i in range(nbytes):
        x = data[i]
        data[i] = np.uint8((x >> 4) | (x << 4))


@_njit(boundscheck=False)
def _rvl_encode(
    flat: np.ndarray,
    codes: np.ndarray,
    bits: np.ndarray,
    pcodes: np.ndarray,
    pbits: np.ndarray,
    out: np.ndarray,
) -> np.uint64:
    """All passes and the nibble swap in one call (one dispatch: unboxing arrays costs
    microseconds per argument); ``flat`` 8-byte aligned, ``codes``/``bits`` padded to a multiple of
    8 pixels, ``pcodes``/``pbits`` half that, ``out`` the worst case. Returns the stream's length
    in bytes, at ``out.view(uint8)``."""
    n = flat.size
    n4 = n // 4 * 4
    _rvl_codes(flat, codes, bits)
    _rvl_pairs(codes[:n4].view(np.uint32), bits[:n4].view(np.uint16), pcodes, pbits)
    nbytes = _rvl_pack(
        flat,
        flat[:n4].view(np.uint64),
        pcodes[: n4 // 2].view(np.uint64),
        pbits[: n4 // 2].view(np.uint16),
        out,
    )
    _swap_nibbles(out.view(np.uint8), nbytes)
    return nbytes


@_njit(inline="always", boundscheck=True)
def _get_vle(data: np.ndarray, q: int, nnib: int) -> tuple[int, int]:
    """One variable-length number from nibble ``q``: (value, next q); value -1 when the stream runs
    short, -3 when the number has more than 60 bits (corrupt: it would overflow int64)."""
    val = 0
    shift = 0
    while True:
        if q >= nnib:
            return -1, q
        if shift > 60:
            return -3, q
        b = np.int64(data[q >> 1])
        x = (b >> 4) if (q & 1) == 0 else (b & 15)
        q += 1
        val |= (x & 7) << shift
        shift += 3
        if (x & 8) == 0:
            return val, q


@_njit(boundscheck=True)
def _rvl_decode(data: np.ndarray, out: np.ndarray, lut: np.ndarray) -> int:
    """Decode into ``out`` (flat uint16), each value mapped through ``lut`` (65536 entries: the identity, or
    device units to mm, so export needs no second pass; ``lut[0]`` must be 0, as zero runs are written as 0);
    returns pixels written (== out.size), or a negative code:
    -1 the stream runs short, -2 a run goes past the end of the image (corrupt, or another size),
    -3 a number longer than 60 bits (corrupt), -4 data left after the last pixel (another size).

    Every count is checked before it is used, so corrupt input cannot index outside ``out`` (the
    boundscheck stays on as a second guard).
    """
    n = out.size
    nnib = data.size * 2
    q = 0
    i = 0
    prev = np.int64(0)
    while i < n:
        zeros, q = _get_vle(data, q, nnib)
        if zeros < 0:
            return zeros
        nonzeros, q = _get_vle(data, q, nnib)
        if nonzeros < 0:
            return nonzeros
        if zeros > n - i or nonzeros > n - i - zeros:
            return -2
        out[i : i + zeros] = 0  # one fill (checked above to fit), not a bounds-checked store per pixel
        i += zeros
        for _ in range(nonzeros):
            val, q = _get_vle(data, q, nnib)
            if val < 0:
                return val
            prev = prev + ((val >> 1) ^ -(val & 1))
            out[i] = lut[prev & 0xFFFF]
            i += 1
    # the encoder pads to a whole byte with at most one zero nibble
    if nnib - q > 1 or (nnib - q == 1 and (data[nnib // 2 - 1] & 15) != 0):
        return -4
    return i


@_njit(boundscheck=False)
def _left_delta_zigzag(flat: np.ndarray, out: np.ndarray) -> None:
    prev = np.int32(0)
    for p in range(flat.size):
        v = np.int32(flat[p])
        d = (
            (v - prev + 32768) & 0xFFFF
        ) - 32768  # wrap to int16 so the zigzag code fits uint16
        prev = v
        out[p] = np.uint16(((d << 1) ^ (d >> 31)) & 0xFFFF)


@_njit(boundscheck=False)
def _undo_left_delta_zigzag(u: np.ndarray, out: np.ndarray) -> None:
    prev = np.int32(0)
    for p in range(u.size):
        val = np.int32(u[p])
        prev = (prev + ((val >> 1) ^ -(val & 1))) & 0xFFFF
        out[p] = np.uint16(prev)


_HEAD_BYTES = (
    256  # room in front of the rvl output for the message header (encode_field)
)
_HEAD_WORDS = _HEAD_BYTES // 4


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        b = value & 0x7F
        value >>= 7
        if value:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


@_njit(boundscheck=False)
def _preview_mm_kernel(
    depth: np.ndarray, step: int, scale_mm: float, out: np.ndarray
) -> None:
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] = np.uint16(min(depth[i * step, j * step] * scale_mm, 65535.0))


def preview_mm(depth: np.ndarray, step: int, scale_mm: float) -> np.ndarray:
    """``depth[::step, ::step]`` in mm (device units x ``scale_mm``, truncated, clipped to 65535) as
    uint16, in one pass (the numpy version made three temporaries: ~0.1 ms per preview here)."""
    if step < 1:
        raise ValueError(f"preview step must be >= 1, got {step}")
    out = np.empty((-(-depth.shape[0] // step), -(-depth.shape[1] // step)), np.uint16)
    _preview_mm_kernel(depth, step, float(scale_mm), out)
    return out


class DepthEncoder:
    """Reusable encoder (keeps its scratch buffers: no per-frame allocation beyond the output bytes)."""

    def __init__(self, codec: str = DEFAULT_CODEC) -> None:
        if codec not in CODECS:
            raise ValueError(
                f"unknown depth codec {codec!r}; choose one of {', '.join(CODECS)}"
            )
        self.codec = codec
        self._codes = np.empty(
            0, np.uint16
        )  # rvl pass 1, per pixel (padded to 8 pixels)
        self._bits = np.empty(0, np.uint8)
        self._pcodes = np.empty(0, np.uint32)  # rvl pass 1b, per pixel pair
        self._pbits = np.empty(0, np.uint8)
        self._out32 = np.empty(0, np.uint32)  # rvl output words (worst case)
        self._aligned = np.empty(
            0, np.uint16
        )  # copy of a frame not 8-byte aligned (rare)
        self._u16 = np.empty(0, np.uint16)
        self._zstd = zstandard.ZstdCompressor(level=1)

    def encode(self, depth: np.ndarray) -> bytes:
        """Compress a (height, width) uint16 image; ``raw`` returns its bytes unchanged."""
        return bytes(self.encode_view(depth))

    def encode_field(
        self, depth: np.ndarray, head: bytes, field_number: int
    ) -> memoryview | bytes:
        """``head`` (a serialised protobuf message) plus the encoded image as its length-delimited
        field ``field_number``: the whole message, with no copy of the payload for ``rvl`` (the
        header is written into the room kept in front of the encoder's output; a view valid until
        the next call). Protobuf parsers accept fields in any order, so this is an ordinary encoding.
        """
        payload = self.encode_view(depth)
        prefix = bytearray(head)
        prefix += _varint((field_number << 3) | 2)
        prefix += _varint(len(payload))
        if self.codec != "rvl" or len(prefix) > _HEAD_BYTES:
            return b"".join((prefix, payload))
        start = _HEAD_BYTES - len(prefix)
        data = self._out32.view(np.uint8)
        data[start:_HEAD_BYTES] = np.frombuffer(prefix, np.uint8)
        return memoryview(data)[start : _HEAD_BYTES + len(payload)]

    def encode_view(self, depth: np.ndarray) -> memoryview:
        """Like ``encode`` but without the final copy: a view valid until the next call (the writer
        copies it once, straight into the serialised message)."""
        if depth.dtype != np.uint16 or depth.ndim != 2:
            raise ValueError(
                f"depth image must be 2-D uint16, got {depth.dtype} with shape {depth.shape}"
            )
        flat = np.ascontiguousarray(depth).reshape(-1)
        if self.codec == "raw":
            return memoryview(flat).cast("B")
        if self.codec == "rvl":
            n = flat.size
            if flat.ctypes.data % 8:  # the uint64 views need 8-byte alignment
                if self._aligned.size < n:
                    self._aligned = np.empty(n, np.uint16)
                self._aligned[:n] = flat
                flat = self._aligned[:n]
            padded = (n + 7) // 8 * 8
            if self._codes.size < padded:
                self._codes = np.empty(padded, np.uint16)
                self._bits = np.empty(padded, np.uint8)
                self._pcodes = np.empty(padded // 2, np.uint32)
                self._pbits = np.empty(padded // 2, np.uint8)
            worst_words = (
                n * 6 + 64
            ) // 8 + 2  # every pixel a 6-nibble code, plus run lengths
            if self._out32.size < _HEAD_WORDS + worst_words:
                self._out32 = np.empty(_HEAD_WORDS + worst_words, np.uint32)
            nbytes = _rvl_encode(
                flat,
                self._codes,
                self._bits,
                self._pcodes,
                self._pbits,
                self._out32[_HEAD_WORDS:],
            )
            data = self._out32.view(np.uint8)
            return memoryview(data)[_HEAD_BYTES : _HEAD_BYTES + nbytes]
        if self._u16.size < flat.size:
            self._u16 = np.empty(flat.size, np.uint16)
        u = self._u16[: flat.size]
        _left_delta_zigzag(flat, u)
        planes = (
            u.view(np.uint8).reshape(-1, 2).T
        )  # [low bytes; high bytes] (little-endian)
        return memoryview(self._zstd.compress(np.ascontiguousarray(planes).tobytes()))


_warmed = False  # warm_up() has run (and passed its self-test) in this process


def warm_up() -> None:
    """Compile (or load from numba's cache) every codec kernel now, not on the first live frame.

    The writer calls this in ``start()``: a first-time compile takes seconds, during which a live queue
    would overflow.
    """
    global _warmed
    if _warmed:  # once per process: every take's writer calls this
        return
    started_s = time.monotonic()
    log.debug(
        "preparing the depth codec (compiled once after an install, a few seconds; "
        "later runs load it from numba's cache)"
    )
    img = np.array([[0, 1, 2], [900, 0, 65535]], np.uint16)
    frozen = img.copy()
    frozen.setflags(
        write=False
    )  # frames from np.frombuffer are read-only: a second numba signature
    for image in (img, frozen):
        if preview_mm(image, 1, 2.0)[1, 2] != 65535:
            raise RuntimeError("depth preview kernel self-test failed")
    for codec in CODECS:
        for image in (img, frozen):
            data = DepthEncoder(codec).encode(image)
            for payload in (
                data,
                bytearray(data),
            ):  # bytes (read-only) and writable buffers
                if not np.array_equal(decode_depth(payload, codec, 3, 2), img):
                    raise RuntimeError(f"depth codec {codec} self-test failed")
                if not np.array_equal(decode_depth(payload, codec, 3, 2, 0.000125), depth_to_mm(img, 0.000125)):
                    raise RuntimeError(f"depth codec {codec} self-test (to mm) failed")
    took_s = time.monotonic() - started_s
    # INFO only when it was a compile (seconds, once after an install): a cache load is not news
    log.log(logging.INFO if took_s > 1.0 else logging.DEBUG, "depth codec ready in %.1f s", took_s)
    _warmed = True


def encode_depth(depth: np.ndarray, codec: str = DEFAULT_CODEC) -> bytes:
    """One-off encode (allocates scratch each call; the writer uses a ``DepthEncoder``)."""
    return DepthEncoder(codec).encode(depth)


_RVL_ERRORS = {
    -1: "the stream ends early",
    -2: "a run goes past the end of the image (corrupt, or the image has another size)",
    -3: "a number longer than 60 bits (corrupt)",
    -4: "bytes are left after the last pixel (corrupt, or the image has another size)",
}


def check_depth_size(width: int, height: int) -> None:
    """Raise DepthCodecError when a frame's declared width x height is past MAX_DEPTH_PIXELS."""
    if width * height > MAX_DEPTH_PIXELS:
        raise DepthCodecError(f"depth frame declares {width}x{height} pixels, more than the "
                              f"{MAX_DEPTH_PIXELS} this reader accepts (corrupt or hostile)")


@_njit(boundscheck=False)
def _map_through(flat: np.ndarray, lut: np.ndarray, out: np.ndarray) -> None:
    for p in range(flat.size):
        out[p] = lut[flat[p]]


IDENTITY_LUT = np.arange(65536, dtype=np.uint16)
IDENTITY_LUT.setflags(write=False)


@functools.lru_cache(maxsize=16)
def mm_lut(depth_scale_m: float) -> np.ndarray:
    """Device units -> uint16 mm for every uint16 value: ``rint(v * scale * 1000)`` clipped to 0..65535
    (float64 product, round half to even). Read-only; one per scale, cached (a recording has one)."""
    factor = float(depth_scale_m) * 1000.0
    if not np.isfinite(factor):
        raise ValueError(f"depth_scale_m={depth_scale_m!r} is not a finite number")
    lut = np.rint(np.arange(65536, dtype=np.float64) * factor).clip(0, 65535).astype(np.uint16)
    lut.setflags(write=False)
    return lut


def depth_to_mm(depth: np.ndarray, depth_scale_m: float) -> np.ndarray:
    """Depth in device units as uint16 millimetres: ``rint(depth * scale * 1000)`` clipped to 0..65535.

    One table look-up per pixel (``mm_lut``) instead of numpy's four temporaries (multiply, rint, clip,
    cast), with the same values; a scale that is not a finite number, or an image that is not uint16,
    takes numpy's path (whatever it gives, the same as before).
    """
    factor = float(depth_scale_m) * 1000.0
    if not np.isfinite(factor) or depth.dtype != np.uint16:
        return np.rint(depth * factor).clip(0, 65535).astype(np.uint16)
    src = np.ascontiguousarray(depth)
    out = np.empty(src.shape, np.uint16)
    _map_through(src.reshape(-1), mm_lut(depth_scale_m), out.reshape(-1))
    return out


def decode_depth(data: bytes, codec: str, width: int, height: int, mm_scale_m: float | None = None) -> np.ndarray:
    """Decode a payload written by ``DepthEncoder`` back to a (height, width) uint16 image.

    With ``mm_scale_m`` (the frame's ``depth_scale_m``) the image comes in millimetres, as
    ``depth_to_mm`` gives them, converted while decoding where the codec allows (rvl). Raises
    DepthCodecError for a corrupt payload, and for a declared size past MAX_DEPTH_PIXELS before
    allocating anything (a 60000x60000 header would otherwise ask for 7 GB).
    """
    if mm_scale_m is not None and (codec != "rvl" or not np.isfinite(float(mm_scale_m) * 1000.0)):
        return depth_to_mm(decode_depth(data, codec, width, height), mm_scale_m)
    check_depth_size(width, height)
    n = width * height
    if codec == "raw":
        if len(data) != 2 * n:
            raise DepthCodecError(
                f"raw depth has {len(data)} bytes, expected {2 * n} for {width}x{height}"
            )
        return np.frombuffer(data, np.uint16).reshape(height, width).copy()
    if codec == "rvl":
        out = np.empty(n, np.uint16)
        got = _rvl_decode(np.frombuffer(data, np.uint8), out,
                          IDENTITY_LUT if mm_scale_m is None else mm_lut(mm_scale_m))
        if got != n:
            raise DepthCodecError(
                f"rvl depth payload of {len(data)} bytes does not decode to {width}x{height}: "
                + _RVL_ERRORS.get(got, f"decoder returned {got}")
            )
        return out.reshape(height, width)
    if codec == "delta-zstd":
        try:
            # a frame header declaring its size makes zstandard allocate that size whatever
            # max_output_size says: check it first, so a corrupt header cannot ask for gigabytes
            declared = zstandard.frame_content_size(data)
            if declared not in (-1, 2 * n):
                raise DepthCodecError(
                    f"delta-zstd depth declares {declared} bytes, expected {2 * n} for {width}x{height}"
                )
            planes = zstandard.ZstdDecompressor().decompress(
                data, max_output_size=2 * n
            )
        except zstandard.ZstdError as exc:
            raise DepthCodecError(
                f"delta-zstd depth payload does not decompress: {exc}"
            ) from exc
        if len(planes) != 2 * n:
            raise DepthCodecError(
                f"delta-zstd depth has {len(planes)} bytes, expected {2 * n}"
            )
        u = (
            np.frombuffer(planes, np.uint8)
            .reshape(2, n)
            .T.copy()
            .view(np.uint16)
            .reshape(-1)
        )
        out = np.empty(n, np.uint16)
        _undo_left_delta_zigzag(u, out)
        return out.reshape(height, width)
    raise DepthCodecError(
        f"unknown depth codec {codec!r} (this reader knows {', '.join(CODECS)})"
    )
