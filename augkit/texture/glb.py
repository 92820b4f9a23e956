"""Binary glTF 2.0 (GLB) files of textured meshes: written by trimesh, byte-reproducibly.

A GLB holds one triangle mesh: positions in the object frame (metres), UVs and the texture as
an embedded PNG base-colour image (metallic 0, roughness 1). The colours are the image's own
(lighting baked in), so the material carries ``KHR_materials_unlit`` and viewers that know the
extension (Blender, three.js, ...) draw it flat; the texture's sampler clamps to the edge (the
glTF default, repeat, would blend the crop's opposite borders). trimesh, pyrender, MeshLab and
Blender open it with its texture. trimesh's exporter is used rather than a hand-written glTF
writer: it follows the spec (buffer alignment, accessor bounds, the v-flip of UVs) and is what
the render stage loads with; only the material's JSON is amended here.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from augkit.texture.texturing import TexturedMesh


def glb_bytes(mesh: TexturedMesh) -> bytes:
    """The GLB of a :class:`TexturedMesh` (same mesh -> same bytes)."""
    import trimesh

    tm = mesh.to_trimesh()
    # Vertex normals are left out on purpose: the mesh is drawn unlit, and leaving them out
    # keeps the file small and independent of trimesh's normal smoothing.
    return _amend_material(trimesh.exchange.gltf.export_glb(trimesh.Scene(tm), include_normals=False))


_CLAMP_TO_EDGE, _LINEAR, _LINEAR_MIPMAP_LINEAR = 33071, 9729, 9987


def _amend_material(glb: bytes) -> bytes:
    """Mark the materials unlit and give every texture a clamp-to-edge, linear sampler."""
    import json
    import struct

    magic, version, _ = struct.unpack_from("<4sII", glb, 0)
    n_json, kind = struct.unpack_from("<I4s", glb, 12)
    if magic != b"glTF" or version != 2 or kind != b"JSON":
        raise ValueError("not a glTF 2.0 binary")
    doc = json.loads(glb[20 : 20 + n_json])
    rest = glb[20 + n_json :]
    doc["samplers"] = [
        {"magFilter": _LINEAR, "minFilter": _LINEAR_MIPMAP_LINEAR, "wrapS": _CLAMP_TO_EDGE, "wrapT": _CLAMP_TO_EDGE}
    ]
    for t in doc.get("textures", []):
        t["sampler"] = 0
    for m in doc.get("materials", []):
        m.setdefault("extensions", {})["KHR_materials_unlit"] = {}
    used = doc.setdefault("extensionsUsed", [])
    if "KHR_materials_unlit" not in used:
        used.append("KHR_materials_unlit")
    text = json.dumps(doc, separators=(",", ":"), sort_keys=True).encode()
    text += b" " * (-len(text) % 4)  # JSON chunks are padded with spaces to 4 bytes
    body = struct.pack("<I4s", len(text), b"JSON") + text + rest
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def read_glb(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Load a library GLB back with trimesh: (vertices (V, 3), faces (F, 3), uv (V, 2), texture (Ht, Wt, 3) uint8).

    UVs in trimesh's convention (origin bottom-left). Raises ValueError if the file has no texture.
    """
    import trimesh

    m = trimesh.load(Path(path), force="mesh")
    vis = m.visual
    if getattr(vis, "kind", None) != "texture" or vis.uv is None:
        raise ValueError(f"{path}: the mesh has no texture coordinates")
    mat = vis.material
    img = getattr(mat, "baseColorTexture", None) or getattr(mat, "image", None)
    if img is None:
        raise ValueError(f"{path}: the mesh has no base-colour texture")
    tex = np.asarray(img.convert("RGB"))
    return np.asarray(m.vertices), np.asarray(m.faces), np.asarray(vis.uv, dtype=np.float64), tex
