"""Frames the Python writer encodes, for the extension's node tests (test/depth.test.ts).

Writes one JSON file: per case the bighand.v1.CompressedDepth fields as the writer serialises them
(recording/messages.compressed_depth with the writer's DepthEncoder, parsed back from the protobuf bytes),
and what the Python reader makes of them: the SHA-256 of the decoded pixels (little-endian uint16), or
the error it refuses the payload with. The cases: demo-session frames (the mock camera's), a seeded
synthetic image with odd size, zero runs and extreme values, and cut / resized / garbage payloads.

    python foxglove/extension/test/make_fixtures.py foxglove/extension/build-test/fixtures/frames.json
"""

from __future__ import annotations

import base64
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from bighand_capture.recording import messages as M  # noqa: E402
from bighand_capture.recording import proto  # noqa: E402
from bighand_capture.recording import schemas as S  # noqa: E402
from bighand_capture.recording.codecs import DepthCodecError, DepthEncoder, decode_depth  # noqa: E402
from bighand_capture.recording.reader import RecordingReader  # noqa: E402
from drivers.depth.frame import DepthFrame, TimestampDomain  # noqa: E402


def frame(depth: np.ndarray, sequence: int) -> DepthFrame:
    h, w = depth.shape
    return DepthFrame(depth=np.ascontiguousarray(depth, np.uint16), depth_scale_m=0.000125, width=w, height=h,
                      pixel_format="Z16", device_time_ns=None, domain=TimestampDomain.SYSTEM, sequence=sequence,
                      host_ns=1_000_000_000 + sequence)


def case(name: str, msg: proto.CompressedDepth) -> dict:
    """The message's fields and the Python reader's verdict on them."""
    out = {"name": name, "width": msg.width, "height": msg.height, "codec": msg.codec, "frame_id": msg.frame_id,
           "data_b64": base64.b64encode(msg.data).decode()}
    try:
        px = decode_depth(msg.data, msg.codec, msg.width, msg.height)
        out["sha256"] = hashlib.sha256(px.astype("<u2").tobytes()).hexdigest()
    except DepthCodecError as exc:
        out["error"] = str(exc)
    return out


def main() -> None:
    images = []
    for _, _, m, _ in RecordingReader(ROOT / "fixtures" / "demo" / "session.mcap").iter_messages([S.TOPIC_DEPTH_COMPRESSED]):
        if m.sequence in (0, 120):
            images.append((f"demo{m.sequence}", decode_depth(m.data, m.codec, m.width, m.height)))
    rng = np.random.default_rng(16)
    synth = rng.integers(0, 65536, (23, 37)).astype(np.uint16)
    synth[3:9, :] = 0  # zero runs across rows
    synth[12, 5:30] = 65535
    synth[13, 5:30] = 1  # large deltas both ways
    synth[-1, -3:] = 0  # the image ends in a run of zeros
    images.append(("synthetic37x23", synth))
    cases = []
    for codec in ("rvl", "delta-zstd"):
        enc = DepthEncoder(codec)
        for i, (name, img) in enumerate(images):
            msg = proto.CompressedDepth.FromString(bytes(M.compressed_depth(enc, frame(img, i), 10**9 + i)))
            cases.append(case(f"{name}/{codec}", msg))
            if name != "demo0":
                continue
            cut = proto.CompressedDepth()
            cut.CopyFrom(msg)
            cut.data = msg.data[: len(msg.data) // 2]
            cases.append(case(f"{name}/{codec}/cut", cut))
            resized = proto.CompressedDepth()
            resized.CopyFrom(msg)
            resized.height = msg.height - 1
            cases.append(case(f"{name}/{codec}/other-size", resized))
            garbage = proto.CompressedDepth()
            garbage.CopyFrom(msg)
            garbage.data = bytes(rng.integers(0, 256, 4000, dtype=np.uint8))
            cases.append(case(f"{name}/{codec}/garbage", garbage))
    out = Path(sys.argv[1])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"cases": cases}))
    print(f"{out}: {len(cases)} cases, {sum('error' in c for c in cases)} refused by the Python reader")


if __name__ == "__main__":
    main()
