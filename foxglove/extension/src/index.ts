import { ExtensionContext } from "@foxglove/extension";

import { CompressedDepth, compressedDepthToRawImage } from "./depth";

// Full-resolution depth of bighand-capture recordings (and of the live view) in Foxglove's image panel:
// /camera/depth/compressed (bighand.v1.CompressedDepth, RVL or delta-zstd) shown as foxglove.RawImage.
export function activate(extensionContext: ExtensionContext): void {
  extensionContext.registerMessageConverter({
    type: "schema",
    fromSchemaName: "bighand.v1.CompressedDepth",
    toSchemaName: "foxglove.RawImage",
    converter: (msg: CompressedDepth, event) => compressedDepthToRawImage(msg, event.receiveTime),
  });
}
