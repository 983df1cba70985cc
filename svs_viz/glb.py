"""A binary glTF 2.0 (.glb) of one coloured triangle mesh: a JSON chunk, then a BIN chunk
holding the vertex, normal, colour and index arrays (glTF 2.0 spec, "GLB File Format").

Hand-written (about 60 lines) because open3d's writer puts the buffer as base64 text in
the JSON chunk, which open3d's own reader rejects ("Buffer view ... out of range"), and no
glTF library is a dependency of the project; trimesh, open3d, Blender and three.js read
this layout."""

from __future__ import annotations

import json
import struct

import numpy as np

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
FLOAT, UINT32 = 5126, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963


def _pad(data: bytes, fill: bytes) -> bytes:
    return data + fill * (-len(data) % 4)


def glb_bytes(positions: np.ndarray, triangles: np.ndarray, colours_rgb: np.ndarray,
              normals: np.ndarray | None = None) -> bytes:
    """The .glb file of a mesh.

    Args:
        positions: (N, 3) float32 vertex positions, metres, in glTF's axes (y up, -z ahead).
        triangles: (M, 3) vertex indices, counter-clockwise seen from the front.
        colours_rgb: (N, 3) uint8 vertex colours (sRGB; stored as float COLOR_0, linear,
            which every reader accepts).
        normals: (N, 3) unit normals, or None.
    Returns:
        The whole file: 12-byte header, JSON chunk, BIN chunk.
    """
    pos = np.ascontiguousarray(positions, np.float32).reshape(-1, 3)
    idx = np.ascontiguousarray(triangles, np.uint32).reshape(-1)
    srgb = np.asarray(colours_rgb, np.float32).reshape(-1, 3) / 255.0
    # glTF vertex colours are linear: sRGB -> linear so a viewer shows the photo's colours
    lin = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4).astype(np.float32)
    arrays = [("POSITION", pos), ("COLOR_0", lin)]
    if normals is not None:
        arrays.append(("NORMAL", np.ascontiguousarray(normals, np.float32).reshape(-1, 3)))
    blob, views, accessors, attributes = b"", [], [], {}
    for name, arr in arrays:
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": arr.nbytes,
                      "target": ARRAY_BUFFER})
        acc = {"bufferView": len(views) - 1, "componentType": FLOAT, "count": int(len(arr)),
               "type": "VEC3"}
        if name == "POSITION":   # required for POSITION by the spec
            acc["min"] = pos.min(axis=0).tolist() if len(pos) else [0, 0, 0]
            acc["max"] = pos.max(axis=0).tolist() if len(pos) else [0, 0, 0]
        accessors.append(acc)
        attributes[name] = len(accessors) - 1
        blob += arr.tobytes()
    views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": idx.nbytes,
                  "target": ELEMENT_ARRAY_BUFFER})
    accessors.append({"bufferView": len(views) - 1, "componentType": UINT32,
                      "count": int(idx.size), "type": "SCALAR"})
    blob = _pad(blob + idx.tobytes(), b"\x00")
    gltf = {"asset": {"version": "2.0", "generator": "svs"}, "scene": 0,
            "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
            # no material: glTF's default one shows the vertex colours (and trimesh reads
            # them as vertex colours, not a texture)
            "meshes": [{"primitives": [{"attributes": attributes, "indices": len(accessors) - 1,
                                        "mode": 4}]}],
            "buffers": [{"byteLength": len(blob)}], "bufferViews": views, "accessors": accessors}
    js = _pad(json.dumps(gltf, separators=(",", ":")).encode(), b" ")
    total = 12 + 8 + len(js) + 8 + len(blob)
    return (struct.pack("<4sII", GLB_MAGIC, 2, total) + struct.pack("<II", len(js), CHUNK_JSON) + js
            + struct.pack("<II", len(blob), CHUNK_BIN) + blob)
