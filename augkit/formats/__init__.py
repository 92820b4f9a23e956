"""The files passed between stages, one module per contract (``docs/pipeline_formats.md``).

* :mod:`augkit.formats.jsonl`: the JSONL reader (``path:line`` errors, a partial-tail mode
  for append journals) and atomic writer they share; :class:`FormatError`, the base error.
* :mod:`augkit.formats.shapes`: SHAPES.jsonl (annotate-shapes -> extract-meshes, train).
* :mod:`augkit.formats.meshlib`: ``MESHLIB/index.jsonl`` (extract-meshes -> render, train).
* :mod:`augkit.formats.manifest`: render's per-frame records and ``manifest.jsonl`` (-> train).
* :mod:`augkit.formats.quality`: the MESHLIB record's quality verdict (written by extract-meshes,
  the gate of render).

Stages read and write these files only through here; this package imports nothing of the
stages (it sits beside :mod:`augkit.io` and :mod:`augkit.errors`).
"""

from augkit.formats.jsonl import FormatError, read_jsonl, write_jsonl
from augkit.formats.manifest import FrameRecord, ManifestFormatError, read_frame_record, read_manifest, write_manifest
from augkit.formats.meshlib import MeshlibFormatError, MeshRecord, read_index, write_index
from augkit.formats.shapes import ShapeRecord, ShapesFormatError, read_shapes, write_shapes

__all__ = [n for n in dir() if not n.startswith("_")]
