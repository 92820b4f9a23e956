"""Textured metric car meshes from annotated KITTI cars (ROI-10D section 3.3, "Simple mesh texturing").

``extract_library`` is the stage (SHAPES.jsonl -> MESHLIB/); ``texture_mesh`` textures one mesh;
``contact_sheet`` draws a library for a person to judge. No OpenGL here: visibility is a CPU
z-buffer (:mod:`augkit.texture.raster`).
"""

from augkit.texture.library import FORMAT_VERSION, LibraryResult, extract_library, index_entry, read_index
from augkit.texture.records import RecordError, ShapeRecord, read_shapes
from augkit.texture.texturing import FILLED, MIRRORED, SEEN, TextureConfig, TexturedMesh, texture_mesh


def contact_sheet(*args, **kwargs):
    """See :func:`augkit.texture.sheet.contact_sheet`."""
    from augkit.texture.sheet import contact_sheet as _cs

    return _cs(*args, **kwargs)


__all__ = [
    "FORMAT_VERSION",
    "LibraryResult",
    "extract_library",
    "index_entry",
    "read_index",
    "RecordError",
    "ShapeRecord",
    "read_shapes",
    "FILLED",
    "MIRRORED",
    "SEEN",
    "TextureConfig",
    "TexturedMesh",
    "texture_mesh",
    "contact_sheet",
]
