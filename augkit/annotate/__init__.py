"""Ground-truth shape annotation (ROI-10D section 3.3): fit the shape space to every KITTI car.

``annotate_frames(root, frame_ids, out_path, *, space_path=None, cfg=AnnotateConfig(), seed=0,
workers=1, masks_dir=None, export_dir=None, preview_dir=None, progress=True) -> list[dict]``
writes SHAPES.jsonl (``docs/pipeline_formats.md``) and returns its records.
"""

from augkit.annotate.instances import ExtractConfig, InstanceEvidence, extract_instances
from augkit.annotate.objective import FitConfig, FitProblem, build_problem
from augkit.annotate.pipeline import (
    AnnotateConfig,
    FitInstance,
    FitSetup,
    ShapeFit,
    annotate_frame,
    annotate_frames,
    fit_instance,
)
from augkit.annotate.records import space_sha256, without_seconds
from augkit.annotate.search import SearchResult, greedy_search, refine_gradient
from augkit.annotate.segment import MaskConfig, derive_masks

__all__ = [n for n in dir() if not n.startswith("_")]
