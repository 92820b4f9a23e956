"""Hyper-parameters of the TSDF autoencoder, importable without torch (a shape space file stores them)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class AutoencoderConfig:
    """Hyper-parameters of the TSDF autoencoder and its training."""

    latent_dim: int = 6
    """Size of the latent vector (the paper: 6)."""
    steps: int = 1500
    """Number of Adam steps."""
    batch_size: int = 32
    """Training TSDFs per step (all of them when there are fewer)."""
    lr: float = 2e-3
    """Adam learning rate (cosine-decayed to 5 % over the steps)."""
    w_norm: float = 0.1
    """Weight of the unit-norm term ``|(||E(phi)|| - 1)|``."""
    w_tv: float = 0.02
    """Weight of the total-variation term ``|grad D(E(phi))|``."""
    threads: int = 2
    """torch intra-op threads; fixed because the reduction order (hence the bytes) depends on it."""
