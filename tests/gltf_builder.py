"""Build small glTF files byte by byte for the glTF tests (independent of quatanim's writer)."""

from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

COMPONENT = {np.dtype("int8"): 5120, np.dtype("uint8"): 5121, np.dtype("int16"): 5122,
             np.dtype("uint16"): 5123, np.dtype("uint32"): 5125, np.dtype("float32"): 5126}
TYPES = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}


@dataclass
class Builder:
    """Accumulates one buffer, its views and accessors, nodes and animations."""

    blob: bytearray = field(default_factory=bytearray)
    tree: dict[str, Any] = field(default_factory=lambda: {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": []}], "nodes": [],
        "animations": [], "accessors": [], "bufferViews": [],
    })

    def view(self, data: bytes, stride: int | None = None) -> int:
        self.blob.extend(b"\0" * (-len(self.blob) % 4))
        spec = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)}
        if stride:
            spec["byteStride"] = stride
        self.blob.extend(data)
        self.tree["bufferViews"].append(spec)
        return len(self.tree["bufferViews"]) - 1

    def accessor(self, values: np.ndarray, normalized: bool = False, stride: int | None = None,
                 **extra: Any) -> int:
        values = np.asarray(values)
        if values.ndim == 1:
            values = values[:, None]
        data = values.tobytes()
        if stride:  # interleave padding after each element
            element = values.itemsize * values.shape[1]
            rows = [data[i:i + element] + b"\xee" * (stride - element) for i in range(0, len(data), element)]
            data = b"".join(rows)
        spec = {"bufferView": self.view(data, stride), "componentType": COMPONENT[values.dtype],
                "count": int(values.shape[0]), "type": TYPES[values.shape[1]], **extra}
        if normalized:
            spec["normalized"] = True
        if values.shape[1] == 1 and values.dtype == np.float32:
            spec["min"], spec["max"] = [float(values.min())], [float(values.max())]
        self.tree["accessors"].append(spec)
        return len(self.tree["accessors"]) - 1

    def node(self, name: str | None = None, parent: int | None = None, **extra: Any) -> int:
        node = {**({"name": name} if name is not None else {}), **extra}
        self.tree["nodes"].append(node)
        index = len(self.tree["nodes"]) - 1
        if parent is None:
            self.tree["scenes"][0]["nodes"].append(index)
        else:
            self.tree["nodes"][parent].setdefault("children", []).append(index)
        return index

    def animation(self, name: str | None = None) -> dict[str, Any]:
        clip: dict[str, Any] = {"channels": [], "samplers": []}
        if name is not None:
            clip["name"] = name
        self.tree["animations"].append(clip)
        return clip

    def channel(self, clip: dict[str, Any], node: int, path: str, times, values, interpolation: str = "LINEAR",
                normalized: bool = False, stride: int | None = None) -> None:
        sampler = {"input": self.accessor(np.asarray(times, dtype=np.float32)),
                   "output": self.accessor(values, normalized, stride), "interpolation": interpolation}
        clip["samplers"].append(sampler)
        clip["channels"].append({"sampler": len(clip["samplers"]) - 1, "target": {"node": node, "path": path}})

    def finish(self) -> dict[str, Any]:
        self.tree["buffers"] = [{"byteLength": len(self.blob)}]
        return self.tree

    def write_gltf(self, path: Path, bin_name: str | None = None) -> Path:
        tree = self.finish()
        if bin_name:
            tree["buffers"][0]["uri"] = bin_name
            (path.parent / bin_name).write_bytes(bytes(self.blob))
        else:
            tree["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(
                bytes(self.blob)).decode()
        path.write_text(json.dumps(tree))
        return path

    def write_glb(self, path: Path) -> Path:
        tree = self.finish()
        text = json.dumps(tree).encode()
        text += b" " * (-len(text) % 4)
        blob = bytes(self.blob) + b"\0" * (-len(self.blob) % 4)
        total = 12 + 8 + len(text) + 8 + len(blob)
        path.write_bytes(struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<II", len(text), 0x4E4F534A) + text
                         + struct.pack("<II", len(blob), 0x004E4942) + blob)
        return path
