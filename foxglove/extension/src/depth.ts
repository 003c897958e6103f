// Decoders of bighand.v1.CompressedDepth payloads (docs/FORMAT.md; the Python side is
// bighand_capture/recording/codecs.py) and the conversion to foxglove.RawImage.
//
// Hand-written: RVL is the project's own depth codec (no npm package decodes it); delta-zstd is a
// left-neighbour zigzag delta split into byte planes, then zstd, which fzstd (a maintained pure-JS
// zstd decoder) undoes. Every count is checked before it is used, so a cut or corrupt payload is
// refused with a DepthCodecError naming what is wrong, never decoded into a wrong image.

import { decompress } from "fzstd";

export class DepthCodecError extends Error {
  constructor(message: string) {
    super(message);
    this.name = "DepthCodecError";
  }
}

/** The fields of bighand.v1.CompressedDepth the converter reads (as Foxglove hands a decoded message). */
export interface CompressedDepth {
  capture_ns?: bigint | number;
  sequence?: bigint | number;
  frame_id: string;
  width: number;
  height: number;
  depth_scale_m?: number;
  codec: string;
  data: Uint8Array;
}

/** foxglove.RawImage as the image panel takes it: 16UC1, little-endian device units. */
export interface RawImage {
  timestamp: { sec: number; nsec: number };
  frame_id: string;
  width: number;
  height: number;
  encoding: string;
  step: number;
  data: Uint8Array;
}

const RVL_ERRORS: Record<number, string> = {
  [-1]: "the stream runs short (cut payload)",
  [-2]: "a run goes past the end of the image (corrupt, or another size)",
  [-3]: "a number longer than 60 bits (corrupt)",
  [-4]: "data left after the last pixel (another size)",
};

/** RVL (Wilson 2017) as codecs.py writes it: nibbles high-first, 3 data bits + continuation. */
export function decodeRvl(data: Uint8Array, width: number, height: number): Uint16Array {
  const n = width * height;
  const out = new Uint16Array(n);
  const nnib = data.length * 2;
  let q = 0;
  // one variable-length number from nibble q; negative codes as in codecs.py's _get_vle
  const vle = (): number => {
    let val = 0;
    let shift = 0;
    for (;;) {
      if (q >= nnib) return -1;
      if (shift > 48) return -3; // beyond 2^53 a JS number is not exact: corrupt for any real image
      const b = data[q >> 1]!;
      const x = (q & 1) === 0 ? b >> 4 : b & 15;
      q += 1;
      val += (x & 7) * 2 ** shift;
      shift += 3;
      if ((x & 8) === 0) return val;
    }
  };
  let i = 0;
  let prev = 0;
  while (i < n) {
    const zeros = vle();
    if (zeros < 0) throw rvlError(zeros, data.length, width, height);
    const nonzeros = vle();
    if (nonzeros < 0) throw rvlError(nonzeros, data.length, width, height);
    if (zeros > n - i || nonzeros > n - i - zeros) throw rvlError(-2, data.length, width, height);
    i += zeros; // out is zero-filled
    for (let k = 0; k < nonzeros; k++) {
      const val = vle();
      if (val < 0) throw rvlError(val, data.length, width, height);
      const half = Math.floor(val / 2);
      prev += val % 2 === 1 ? -half - 1 : half; // zigzag
      out[i++] = ((prev % 65536) + 65536) % 65536;
    }
  }
  const left = nnib - q;
  if (left > 1 || (left === 1 && (data[data.length - 1]! & 15) !== 0)) {
    throw rvlError(-4, data.length, width, height);
  }
  return out;
}

function rvlError(code: number, bytes: number, width: number, height: number): DepthCodecError {
  return new DepthCodecError(
    `rvl depth payload of ${bytes} bytes does not decode to ${width}x${height}: ${RVL_ERRORS[code] ?? code}`,
  );
}

/** delta-zstd: zstd of (low-byte plane, high-byte plane) of the zigzag left deltas, row-major. */
export function decodeDeltaZstd(data: Uint8Array, width: number, height: number): Uint16Array {
  const n = width * height;
  let planes: Uint8Array;
  try {
    planes = decompress(data);
  } catch (err) {
    throw new DepthCodecError(`delta-zstd depth payload does not decompress: ${String(err)}`);
  }
  if (planes.length !== 2 * n) {
    throw new DepthCodecError(`delta-zstd depth has ${planes.length} bytes, expected ${2 * n} for ${width}x${height}`);
  }
  const out = new Uint16Array(n);
  let prev = 0;
  for (let p = 0; p < n; p++) {
    const val = planes[p]! | (planes[n + p]! << 8);
    prev = (prev + ((val >> 1) ^ -(val & 1))) & 0xffff;
    out[p] = prev;
  }
  return out;
}

/** Pixels of a CompressedDepth message (device units), whatever its codec. */
export function decodeDepth(msg: CompressedDepth): Uint16Array {
  const { width, height, codec, data } = msg;
  if (!Number.isInteger(width) || !Number.isInteger(height) || width <= 0 || height <= 0) {
    throw new DepthCodecError(`depth size ${width}x${height} is not a positive image size`);
  }
  switch (codec) {
    case "rvl":
      return decodeRvl(data, width, height);
    case "delta-zstd":
      return decodeDeltaZstd(data, width, height);
    case "raw": {
      if (data.length !== 2 * width * height) {
        throw new DepthCodecError(`raw depth has ${data.length} bytes, expected ${2 * width * height}`);
      }
      const out = new Uint16Array(width * height);
      new Uint8Array(out.buffer).set(data);
      return littleEndian(out);
    }
    default:
      throw new DepthCodecError(`unknown depth codec ${JSON.stringify(codec)} (rvl, delta-zstd, raw)`);
  }
}

const HOST_IS_LITTLE_ENDIAN = new Uint8Array(new Uint16Array([1]).buffer)[0] === 1;

function littleEndian(px: Uint16Array): Uint16Array {
  if (!HOST_IS_LITTLE_ENDIAN) {
    for (let i = 0; i < px.length; i++) px[i] = ((px[i]! & 0xff) << 8) | (px[i]! >> 8);
  }
  return px;
}

/** The message converter: bighand.v1.CompressedDepth -> foxglove.RawImage (16UC1, device units).
 *
 * ``logTime`` (the message's log time, epoch) becomes the image's timestamp, as the recording's own
 * RawImage channels carry it, so the skeleton (/hand/skeleton, same times) overlays the right frame;
 * capture_ns is CLOCK_MONOTONIC and would not match. */
export function compressedDepthToRawImage(msg: CompressedDepth, logTime: { sec: number; nsec: number }): RawImage {
  const px = littleEndian(decodeDepth(msg));
  return {
    timestamp: { sec: logTime.sec, nsec: logTime.nsec },
    frame_id: msg.frame_id,
    width: msg.width,
    height: msg.height,
    encoding: "16UC1",
    step: 2 * msg.width,
    data: new Uint8Array(px.buffer, px.byteOffset, px.byteLength),
  };
}
