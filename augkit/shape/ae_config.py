"""Hyper-parameters of the TSDF autoencoder, importable without torch (a shape space file stores them)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class AutoencoderConfig:
    """Hyper-parameters of the TSDF autoencoder and its training."""

    latent_dim: int = 6
    """Size of the latent vector (the paper: 6)."""
    steps: int = 1600
    """Number of Adam steps."""
    batch_size: int = 16
    """Training TSDFs per step (all of them when there are fewer)."""
    lr: float = 2e-3
    """Adam learning rate (cosine-decayed to 5 % over the steps)."""
    w_norm: float = 0.1
    """Weight of the unit-norm term ``|(||E(phi)|| - 1)|``."""
    w_tv: float = 0.002
    """Weight of the total-variation term ``|grad D(E(phi))|`` (small: it erodes wheels and thin gaps)."""
    w_band: float = 4.0
    """Extra weight of the L1 term on voxels within the truncation band (``|phi| < 1``), where the
    surface, the wheels and the gap under the body are; the far field is +-1 and easy."""
    decoder: str = "upconv"
    """``"upconv"``: trilinear x2 upsampling then a 3x3x3 convolution per stage (no checkerboard);
    ``"deconv"``: strided 4x4x4 transposed convolutions (format version 1 spaces)."""
    threads: int = 2
    """torch intra-op threads; fixed because the reduction order (hence the bytes) depends on it."""
