// The converter against frames the Python writer encodes (test/make_fixtures.py writes them; .ci/run
// runs it first): bit-identical pixels for RVL and delta-zstd, and every payload the Python reader
// refuses (cut, another size, garbage) refused here too.

import assert from "node:assert/strict";
import { createHash } from "node:crypto";
import { readFileSync } from "node:fs";
import path from "node:path";
import { test } from "node:test";

import { CompressedDepth, DepthCodecError, compressedDepthToRawImage, decodeDepth } from "../src/depth";

interface Case {
  name: string;
  width: number;
  height: number;
  codec: string;
  frame_id: string;
  data_b64: string;
  sha256?: string;
  error?: string;
}

const FIXTURES = process.env.BIGHAND_DEPTH_FIXTURES ?? path.join(__dirname, "..", "fixtures", "frames.json");

function loadCases(): Case[] {
  let text: string;
  try {
    text = readFileSync(FIXTURES, "utf8");
  } catch {
    throw new Error(`${FIXTURES} missing: run python test/make_fixtures.py ${FIXTURES} first (.ci/run does)`);
  }
  return (JSON.parse(text) as { cases: Case[] }).cases;
}

function message(c: Case): CompressedDepth {
  return { frame_id: c.frame_id, width: c.width, height: c.height, codec: c.codec,
           data: new Uint8Array(Buffer.from(c.data_b64, "base64")) };
}

const cases = loadCases();

test("fixtures cover both codecs, decoded and refused", () => {
  for (const codec of ["rvl", "delta-zstd"]) {
    assert.ok(cases.some((c) => c.codec === codec && c.sha256 !== undefined), codec);
    assert.ok(cases.some((c) => c.codec === codec && c.error !== undefined), codec);
  }
});

for (const c of cases) {
  test(c.name, () => {
    const msg = message(c);
    if (c.sha256 !== undefined) {
      const img = compressedDepthToRawImage(msg, { sec: 1_700_000_000, nsec: 5 });
      assert.equal(img.encoding, "16UC1");
      assert.equal(img.step, 2 * c.width);
      assert.equal(img.data.length, 2 * c.width * c.height);
      assert.deepEqual(img.timestamp, { sec: 1_700_000_000, nsec: 5 });
      assert.equal(createHash("sha256").update(img.data).digest("hex"), c.sha256);
    } else {
      assert.throws(() => decodeDepth(msg), DepthCodecError);
    }
  });
}

test("an unknown codec and a non-image size are refused by name", () => {
  const data = new Uint8Array(8);
  assert.throws(() => decodeDepth({ frame_id: "", width: 2, height: 2, codec: "png", data }), /unknown depth codec "png"/);
  assert.throws(() => decodeDepth({ frame_id: "", width: 0, height: 2, codec: "rvl", data }), /not a positive image size/);
});
