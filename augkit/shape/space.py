r"""The learned shape space: a trained TSDF autoencoder, the training latents and their medians.

A :class:`ShapeSpace` is stored as ONE ``.npz`` file, readable with ``allow_pickle=False``
(only numeric and fixed-width unicode arrays):

==================== ===========================================================
key                  value
==================== ===========================================================
``format_version``   int, :data:`FORMAT_VERSION`
``grid_shape``       (3,) int — :class:`GridSpec` shape (x, y, z)
``grid_pad``         float — GridSpec pad
``grid_truncation``  float — GridSpec truncation
``config_json``      str — the :class:`AutoencoderConfig` as JSON
``meta_json``        str — seed, losses, torch version (no timings: same inputs, same bytes)
``names``            (N,) str — training asset names
``classes``          (N,) str — their classes (small_car, car, large_car, suv)
``dims_lhw``         (N, 3) float — their metric extents (l, h, w), metres
``latents``          (N, d) float — their unit latents
``asset_weights``    (N,) float — their weights in training and in the medians
``median_names``     (M,) str — one per class present, then ``"all"``
``median_latents``   (M, d) float — the Riemannian Weiszfeld medians on the sphere
``encoder/<param>``  float32 — encoder weights (torch ``state_dict`` names)
``decoder/<param>``  float32 — decoder weights
==================== ===========================================================

The bundled space (:func:`bundled_space_path`) is built by ``make shape-space`` from the
parametric family and the bundled CC0 cars; every command that takes a shape space
defaults to it.
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from augkit.errors import ShapeSpaceError
from augkit.io import save_npz
from augkit.resources import bundled_space_path as _p
from augkit.shape.ae_config import AutoencoderConfig
from augkit.shape.grid import GridSpec
from augkit.shape.median import weiszfeld_sphere
from augkit.shape.mesh import tsdf_to_mesh

#: Version 2: KITTI boxes without mirrors, resize-then-convolve decoder with a mean-shape
#: template, per-asset training weights. Version 1 files are refused (rebuild them).
FORMAT_VERSION = 2
CLASSES = ("small_car", "car", "large_car", "suv")


def bundled_space_path() -> Path:
    """Path of the shape space shipped in the repository (``data/shape_space/default.npz``)."""
    return _p()


def slerp(a: np.ndarray, b: np.ndarray, t) -> np.ndarray:
    """Spherical linear interpolation between unit vectors ``a`` and ``b`` (d,) at ``t`` (T,) -> (T, d).

    ``t = 0`` gives ``a``, ``t = 1`` gives ``b``; the path is the shorter great-circle arc.
    """
    a = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    b = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))[:, None]
    omega = np.arccos(np.clip(a @ b, -1.0, 1.0))
    if omega < 1e-9:
        return np.repeat(a[None], len(t), axis=0)
    if np.pi - omega < 1e-9:
        raise ValueError("slerp between antipodal points is not defined")
    out = (np.sin((1 - t) * omega) * a + np.sin(t * omega) * b) / np.sin(omega)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def sample_cap(center: np.ndarray, max_angle: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, d) points uniform (w.r.t. area) on the spherical cap of angular radius ``max_angle`` around ``center``."""
    c = np.asarray(center, dtype=np.float64)
    c = c / np.linalg.norm(c)
    d = len(c)
    if not 0 < max_angle <= np.pi:
        raise ValueError(f"max_angle must be in (0, pi], got {max_angle}")
    # The polar angle theta of a uniform point on S^(d-1) has density ~ sin(theta)^(d-2).
    th = np.linspace(0.0, max_angle, 4097)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (np.sin(th[1:]) ** (d - 2) + np.sin(th[:-1]) ** (d - 2)))])
    theta = np.interp(rng.random(n) * cdf[-1], cdf, th)
    v = rng.standard_normal((n, d))
    v -= (v @ c)[:, None] * c
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return np.cos(theta)[:, None] * c + np.sin(theta)[:, None] * v


def sample_sphere(d: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, d) points uniform on the whole unit sphere."""
    v = rng.standard_normal((n, d))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def class_medians(latents: np.ndarray, classes, weights=None) -> dict[str, np.ndarray]:
    """Riemannian Weiszfeld median of each class present (in :data:`CLASSES` order) and of ``"all"``.

    ``weights`` (N,): per-latent weights (e.g. real CAD cars above generated ones); None = equal.
    """
    classes = np.asarray(classes)
    w = np.ones(len(latents)) if weights is None else np.asarray(weights, dtype=np.float64)
    out = {}
    for c in list(CLASSES) + sorted(set(classes) - set(CLASSES)):
        if (classes == c).any():
            out[c] = weiszfeld_sphere(latents[classes == c], w[classes == c])
    out["all"] = weiszfeld_sphere(latents, w)
    return out


DECODE_THREADS = 1
"""torch threads of every decode in the stages that decode shapes (annotate-shapes,
extract-meshes), in every process: parallelism comes from their ``workers``. One thread is
also faster than two on a busy 2-core machine, and the same count everywhere keeps the bytes
the same for any number of workers (with two threads the decoded TSDF differed in its last
bits between runs)."""


def decoding_space(space: "ShapeSpace") -> "ShapeSpace":
    """The space with its decoder set to :data:`DECODE_THREADS` threads (same weights)."""
    if space.config.threads == DECODE_THREADS:
        return space
    return replace(space, config=replace(space.config, threads=DECODE_THREADS))


@dataclass(frozen=True, eq=False)
class ShapeSpace:
    """A trained shape space; see the module docstring for the file layout."""

    grid: GridSpec
    config: "AutoencoderConfig"  # noqa: F821
    names: tuple[str, ...]
    classes: tuple[str, ...]
    dims_lhw: np.ndarray
    """(N, 3) float64 metric extents of the training assets."""
    latents: np.ndarray
    """(N, d) float64 unit latents of the training assets."""
    medians: dict[str, np.ndarray]
    """name -> (d,) unit latent; one per class present, then ``"all"``."""
    weights: dict[str, np.ndarray] = field(repr=False)
    """``encoder/...`` and ``decoder/...`` float32 weight arrays."""
    meta: dict = field(default_factory=dict)
    asset_weights: np.ndarray | None = None
    """(N,) float64 weight of each training asset in training and in the medians (None: all 1)."""

    @property
    def latent_dim(self) -> int:
        return self.latents.shape[1]

    # -- the networks, built on first use (torch is imported only then) ------------------
    @functools.cached_property
    def _nets(self):
        from augkit.shape import autoencoder as ae

        try:
            enc = ae.arrays_to_state(ae.Encoder(self.grid.shape, self.latent_dim), self.weights, "encoder/")
            dec = ae.arrays_to_state(
                ae.Decoder(self.grid.shape, self.latent_dim, self.config.decoder), self.weights, "decoder/"
            )
        except (KeyError, RuntimeError, ValueError) as e:
            raise ShapeSpaceError(
                f"shape space weights do not fit its grid {self.grid.shape} / latent size: {e}"
            ) from e
        return enc, dec

    def encode(self, tsdfs: np.ndarray) -> np.ndarray:
        """(N, X, Y, Z) TSDFs on :attr:`grid` -> (N, d) float64 unit latents."""
        from augkit.shape import autoencoder as ae

        t = np.asarray(tsdfs, dtype=np.float32)
        if t.ndim == 3:
            t = t[None]
        if t.shape[1:] != tuple(self.grid.shape):
            raise ValueError(f"tsdfs must be (N, {', '.join(map(str, self.grid.shape))}), got {t.shape}")
        return ae.encode(self._nets[0], t, self.config.threads)

    def fit(self, tsdfs: np.ndarray, steps: int = 100, lr: float = 0.05) -> np.ndarray:
        """(N, X, Y, Z) TSDFs -> (N, d) unit latents: :meth:`encode`, then refined by
        gradient descent on the decoder's L1 error (:func:`augkit.shape.autoencoder.fit_latents`)."""
        from augkit.shape import autoencoder as ae

        t = np.asarray(tsdfs, dtype=np.float32)
        if t.ndim == 3:
            t = t[None]
        return ae.fit_latents(self._nets[1], t, self.encode(t), steps, lr, self.config.threads)

    def decode_tsdf(self, latents: np.ndarray) -> np.ndarray:
        """(N, d) or (d,) latents (projected onto the sphere) -> (N, X, Y, Z) float32 TSDFs."""
        from augkit.shape import autoencoder as ae

        z = np.atleast_2d(np.asarray(latents, dtype=np.float64))
        if z.shape[1] != self.latent_dim or not np.isfinite(z).all() or (np.linalg.norm(z, axis=1) == 0).any():
            raise ValueError(f"latents must be finite non-zero (N, {self.latent_dim}), got shape {z.shape}")
        return ae.decode(self._nets[1], z, self.config.threads)

    def decode_mesh(self, latent: np.ndarray, dims_lhw) -> "trimesh.Trimesh":  # noqa: F821
        """One latent (d,) -> mesh in the canonical frame, scaled to ``dims_lhw`` (l, h, w) metres.

        Raises :class:`EmptyIsosurfaceError` when the decoded TSDF has no surface.
        """
        return tsdf_to_mesh(self.decode_tsdf(latent)[0], self.grid, dims_lhw)

    def slerp(self, a: np.ndarray, b: np.ndarray, t) -> np.ndarray:
        """Great-circle interpolation between two latents (or median names); see :func:`slerp`."""
        return slerp(self.median(a) if isinstance(a, str) else a, self.median(b) if isinstance(b, str) else b, t)

    def median(self, name: str) -> np.ndarray:
        """The median latent of a class (or ``"all"``)."""
        if name not in self.medians:
            raise ShapeSpaceError(f"no median {name!r} in this shape space; it has {', '.join(self.medians)}")
        return self.medians[name]

    def class_dims(self, name: str) -> np.ndarray:
        """(3,) median metric extents (l, h, w) of a class's training assets (all of them for ``"all"``)."""
        sel = np.ones(len(self.classes), bool) if name == "all" else np.asarray(self.classes) == name
        if not sel.any():
            raise ShapeSpaceError(f"no training asset of class {name!r}")
        return np.median(self.dims_lhw[sel], axis=0)

    def cap(self) -> tuple[np.ndarray, float]:
        """The spherical cap the training latents occupy: (centre = median of all, angular radius)."""
        c = self.medians["all"]
        return c, float(np.arccos(np.clip(self.latents @ c, -1.0, 1.0)).max())

    # -- file I/O ------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write the space to one ``.npz`` (atomically: a half-written file never appears at ``path``)."""
        path = Path(path)
        arrays = {
            "format_version": np.array(FORMAT_VERSION),
            "grid_shape": np.array(self.grid.shape, dtype=np.int64),
            "grid_pad": np.array(self.grid.pad),
            "grid_truncation": np.array(self.grid.truncation),
            "config_json": np.array(json.dumps(asdict(self.config), sort_keys=True)),
            "meta_json": np.array(json.dumps(self.meta, sort_keys=True)),
            "names": np.array(self.names, dtype=str),
            "classes": np.array(self.classes, dtype=str),
            "dims_lhw": np.asarray(self.dims_lhw, dtype=np.float64),
            "latents": np.asarray(self.latents, dtype=np.float64),
            "asset_weights": (
                np.ones(len(self.latents))
                if self.asset_weights is None
                else np.asarray(self.asset_weights, dtype=np.float64)
            ),
            "median_names": np.array(list(self.medians), dtype=str),
            "median_latents": np.stack(list(self.medians.values())),
            **self.weights,
        }
        # Same arrays -> same bytes (np.savez would stamp the current time into the zip).
        save_npz(path, arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike | None = None) -> "ShapeSpace":
        """Read a space written by :meth:`save` (``None``: the bundled one); raise ShapeSpaceError if malformed."""
        path = bundled_space_path() if path is None else Path(path)
        if not path.is_file():
            hint = " (build it with `make shape-space`)" if path == bundled_space_path() else ""
            raise ShapeSpaceError(f"{path}: no such shape space file{hint}")
        try:
            with np.load(path, allow_pickle=False) as z:
                a = {k: z[k] for k in z.files}
        except Exception as e:  # zipfile / numpy raise many types for a corrupt file
            raise ShapeSpaceError(f"{path}: not a shape space .npz file ({type(e).__name__}: {e})") from e
        required = [
            "format_version",
            "grid_shape",
            "grid_pad",
            "grid_truncation",
            "config_json",
            "names",
            "classes",
            "dims_lhw",
            "latents",
            "median_names",
            "median_latents",
        ]
        missing = [k for k in required if k not in a]
        if missing:
            raise ShapeSpaceError(f"{path}: not a shape space file, missing {', '.join(missing)}")
        if int(a["format_version"]) != FORMAT_VERSION:
            why = (
                (
                    " (version 1 spaces were trained on boxes that include the side mirrors, with a "
                    "transposed-convolution decoder)"
                )
                if int(a["format_version"]) == 1
                else ""
            )
            raise ShapeSpaceError(
                f"{path}: shape space format version {int(a['format_version'])}, this augkit reads "
                f"only version {FORMAT_VERSION}{why}; rebuild it with `augkit shape-space build` "
                f"(the bundled one: `make shape-space`)"
            )
        try:
            grid = GridSpec(tuple(int(s) for s in a["grid_shape"]), float(a["grid_pad"]), float(a["grid_truncation"]))
            config = AutoencoderConfig(**json.loads(str(a["config_json"])))
            meta = json.loads(str(a["meta_json"])) if "meta_json" in a else {}
        except (TypeError, ValueError) as e:
            raise ShapeSpaceError(f"{path}: bad grid or config: {e}") from e
        latents = a["latents"].astype(np.float64)
        n = len(latents)
        if a["names"].shape != (n,) or a["classes"].shape != (n,) or a["dims_lhw"].shape != (n, 3):
            raise ShapeSpaceError(f"{path}: names/classes/dims_lhw do not match {n} latents")
        medians = {str(k): v.astype(np.float64) for k, v in zip(a["median_names"], a["median_latents"])}
        if "all" not in medians:
            raise ShapeSpaceError(f"{path}: has no 'all' median")
        weights = {k: v for k, v in a.items() if k.startswith(("encoder/", "decoder/"))}
        aw = a["asset_weights"].astype(np.float64) if "asset_weights" in a else np.ones(n)
        if aw.shape != (n,):
            raise ShapeSpaceError(f"{path}: asset_weights do not match {n} latents")
        return cls(
            grid,
            config,
            tuple(map(str, a["names"])),
            tuple(map(str, a["classes"])),
            a["dims_lhw"].astype(np.float64),
            latents,
            medians,
            weights,
            meta,
            aw,
        )


def build_space(
    tsdfs: np.ndarray,
    names,
    classes,
    dims_lhw,
    grid: GridSpec,
    cfg=None,
    *,
    seed: int = 0,
    progress: bool = True,
    weights=None,
) -> ShapeSpace:
    """Train the autoencoder on TSDFs and compute the latents and medians of the training assets.

    Parameters
    ----------
    tsdfs : (N, X, Y, Z) float32 — TSDFs of the assets on ``grid``.
    names, classes : (N,) str — asset names and classes.
    dims_lhw : (N, 3) float — asset extents (l, h, w), metres.
    cfg : :class:`AutoencoderConfig` (default config when None).
    seed : training seed; the same inputs and seed give the same weights and latents (bytes).
    weights : (N,) positive float, optional — per-asset weight in the reconstruction loss and in
        the class medians (real CAD cars above generated ones); None = all 1.
    """

    import torch

    from augkit.shape import autoencoder as ae

    cfg = ae.AutoencoderConfig() if cfg is None else cfg
    tsdfs = np.asarray(tsdfs, dtype=np.float32)
    n = len(tsdfs)
    if tsdfs.shape[1:] != tuple(grid.shape):
        raise ShapeSpaceError(f"TSDFs have shape {tsdfs.shape[1:]}, the grid is {grid.shape}")
    if len(names) != n or len(classes) != n or np.shape(dims_lhw) != (n, 3):
        raise ShapeSpaceError(f"need one name, class and (l, h, w) per TSDF ({n})")
    try:
        ae.check_grid_shape(grid.shape)
    except ValueError as e:
        raise ShapeSpaceError(str(e)) from e
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (n,) or not np.isfinite(w).all() or (w <= 0).any():
        raise ShapeSpaceError(f"need one positive finite weight per TSDF ({n}), got shape {w.shape}")
    trained = ae.train_autoencoder(tsdfs, cfg, seed=seed, progress=progress, weights=w)
    latents = ae.encode(trained.encoder, tsdfs, cfg.threads)
    weights_nn = {**ae.state_to_arrays(trained.encoder, "encoder/"), **ae.state_to_arrays(trained.decoder, "decoder/")}
    meta = {
        "seed": seed,
        "n_assets": n,
        "final_loss": float(trained.losses[-1]),
        "final_terms": trained.final_terms,
        "torch": torch.__version__,
    }
    return ShapeSpace(
        grid,
        cfg,
        tuple(map(str, names)),
        tuple(map(str, classes)),
        np.asarray(dims_lhw, dtype=np.float64),
        latents,
        class_medians(latents, classes, w),
        weights_nn,
        meta,
        w,
    )
