r"""The 3D convolutional TSDF autoencoder of ROI-10D (section 3.3) — the one torch module below ``train``.

Architecture (the paper: "4 convolutional layers with filter sizes of 1, 8, 16, 32 for
both E and D ... a fully-connected layer of 6 to represent the latent space"). We read the
filter sizes as the channel counts of the feature maps, so with a ``(X, Y, Z)`` input::

    E: (1, X, Y, Z) -conv-> (8, X/2, ..) -conv-> (16, X/4, ..) -conv-> (32, X/8, ..)
                    -conv-> (32, X/16, ..) -flatten-> fc -> latent (d)
    D: latent (d) -fc-> (32, X/16, ..) -up-> (32, X/8, ..) -up-> (16, X/4, ..)
                    -up-> (8, X/2, ..) -deconv-> (1, X, Y, Z) -tanh-> TSDF in [-1, 1]

where ``up`` is trilinear x2 upsampling then a 3x3x3 convolution (resize-then-convolve: no
checkerboard) and ``deconv`` a 4x4x4 stride-2 transposed convolution (see :class:`Decoder`).
Every conv halves (every up / deconv doubles) each axis, so each grid size must be divisible
by 16; the default grid (64, 32, 32) gives a 32 x 4 x 2 x 2 = 512-value bottleneck.

The decoder only ever sees latents projected onto the unit hypersphere, ``z = E(phi) /
||E(phi)||``; the loss (the paper's eq. for L_tsdf, with weights)::

    L = mean(b * |D(z) - phi|) + w_norm * |(||E(phi)|| - 1)| + w_tv * mean|grad D(z)|

where ``b`` is ``1 + w_band`` on voxels inside the truncation band (``|phi| < 1``: the surface,
the wheels, the gap under the body) and 1 elsewhere, normalised to mean 1 per TSDF (and times
a per-asset weight when given), and ``grad`` is the forward difference along x, y and z
(total variation). Training is
mini-batch Adam (``batch_size`` TSDFs per step, in an order drawn from a seeded
``torch.Generator``) with a cosine learning-rate decay, and bitwise deterministic for a given
seed, thread count and torch build (``torch.use_deterministic_algorithms``).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from augkit.shape.ae_config import AutoencoderConfig

__all__ = ["AutoencoderConfig", "Encoder", "Decoder", "train_autoencoder", "encode", "decode", "fit_latents"]

#: Channel counts of the feature maps, from the input TSDF to the bottleneck.
CHANNELS = (1, 8, 16, 32, 32)


class Encoder(nn.Module):
    """(B, 1, X, Y, Z) TSDF -> (B, d) latent, not yet normalised."""

    def __init__(self, grid_shape: tuple[int, int, int], latent_dim: int):
        super().__init__()
        layers: list[nn.Module] = []
        for c_in, c_out in zip(CHANNELS[:-1], CHANNELS[1:]):
            layers += [nn.Conv3d(c_in, c_out, kernel_size=4, stride=2, padding=1), nn.LeakyReLU(0.2)]
        self.conv = nn.Sequential(*layers)
        self.bottleneck = tuple(s // 16 for s in grid_shape)
        self.fc = nn.Linear(CHANNELS[-1] * int(np.prod(self.bottleneck)), latent_dim)

    def forward(self, tsdf: torch.Tensor) -> torch.Tensor:
        return self.fc(self.conv(tsdf).flatten(1))


class Decoder(nn.Module):
    """(B, d) unit latent -> (B, 1, X, Y, Z) TSDF in [-1, 1].

    ``kind="upconv"`` (default): the first three stages double every axis by trilinear
    interpolation and then apply a 3x3x3 convolution (every output voxel sees the same weights:
    no checkerboard from them); the last, full-resolution stage stays a 4x4x4 stride-2
    transposed convolution to one channel (a 3x3x3 convolution of the 8 upsampled channels at
    full resolution made a training step several times slower). ``kind="deconv"``: four
    transposed convolutions (format version 1 spaces).

    ``upconv`` decoders add a learned full-resolution template before the tanh, initialised to
    the mean training TSDF (:meth:`init_template`): the network models deviations from the
    mean car, so thin parts every car has in about the same place (wheels, the gap under the
    body) are there from the first step and survive training.
    """

    def __init__(self, grid_shape: tuple[int, int, int], latent_dim: int, kind: str = "upconv"):
        super().__init__()
        if kind not in ("upconv", "deconv"):
            raise ValueError(f"decoder kind must be 'upconv' or 'deconv', got {kind!r}")
        self.bottleneck = tuple(s // 16 for s in grid_shape)
        self.fc = nn.Linear(latent_dim, CHANNELS[-1] * int(np.prod(self.bottleneck)))
        rev = CHANNELS[::-1]
        layers: list[nn.Module] = []
        for n, (c_in, c_out) in enumerate(zip(rev[:-1], rev[1:])):
            if kind == "deconv" or n == len(rev) - 2:
                layers.append(nn.ConvTranspose3d(c_in, c_out, kernel_size=4, stride=2, padding=1))
            else:
                layers += [
                    nn.Upsample(scale_factor=2, mode="trilinear", align_corners=False),
                    nn.Conv3d(c_in, c_out, kernel_size=3, padding=1),
                ]
            if n < len(rev) - 2:
                layers.append(nn.LeakyReLU(0.2))
        self.deconv = nn.Sequential(*layers)
        self.template = nn.Parameter(torch.zeros(1, 1, *grid_shape)) if kind == "upconv" else None

    def init_template(self, tsdfs: torch.Tensor) -> None:
        """Start from the mean shape: template = atanh of the mean training TSDF (clipped to +-0.95),
        and the last layer scaled by 0.1, so the first decodes are close to the mean car (wheels
        included) and training learns the deviations from it."""
        with torch.no_grad():
            self.template.copy_(torch.atanh(tsdfs.mean(dim=0, keepdim=True).clamp(-0.95, 0.95)))
            last = self.deconv[-1]
            last.weight.mul_(0.1)
            last.bias.zero_()

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h = nn.functional.leaky_relu(self.fc(z), 0.2)
        out = self.deconv(h.view(-1, CHANNELS[-1], *self.bottleneck))
        return torch.tanh(out if self.template is None else out + self.template)


def check_grid_shape(grid_shape: tuple[int, int, int]) -> None:
    """Raise ValueError unless every grid size is a positive multiple of 16."""
    if len(grid_shape) != 3 or any(s < 16 or s % 16 for s in grid_shape):
        raise ValueError(f"the autoencoder needs grid sizes that are multiples of 16, got {tuple(grid_shape)}")


def project_to_sphere(z: torch.Tensor) -> torch.Tensor:
    """(B, d) -> (B, d) rows scaled to unit norm."""
    return z / z.norm(dim=1, keepdim=True).clamp_min(1e-8)


def total_variation(tsdf: torch.Tensor) -> torch.Tensor:
    """Mean absolute forward difference of (B, 1, X, Y, Z) along the three spatial axes."""
    return (
        (tsdf[:, :, 1:] - tsdf[:, :, :-1]).abs().mean()
        + (tsdf[:, :, :, 1:] - tsdf[:, :, :, :-1]).abs().mean()
        + (tsdf[:, :, :, :, 1:] - tsdf[:, :, :, :, :-1]).abs().mean()
    )


def tsdf_loss(
    encoder: Encoder,
    decoder: Decoder,
    phi: torch.Tensor,
    cfg: AutoencoderConfig,
    sample_weight: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict]:
    """The loss of the module docstring on a (B, 1, X, Y, Z) batch; returns (loss, its terms as floats).

    The L1 term is weighted ``1 + w_band`` inside the truncation band and 1 outside (normalised
    per TSDF so the weights average 1), and per TSDF by ``sample_weight`` (B,) when given.
    """
    z_raw = encoder(phi)
    out = decoder(project_to_sphere(z_raw))
    err = (out - phi).abs()
    if cfg.w_band:
        w = 1.0 + cfg.w_band * (phi.abs() < 0.999).to(phi.dtype)
        err = err * w / w.mean(dim=(1, 2, 3, 4), keepdim=True)
    if sample_weight is not None:
        err = err * (sample_weight / sample_weight.mean()).view(-1, 1, 1, 1, 1)
    rec = err.mean()
    norm = (z_raw.norm(dim=1) - 1.0).abs().mean()
    tv = total_variation(out)
    loss = rec + cfg.w_norm * norm + cfg.w_tv * tv
    return loss, {"rec": rec.item(), "norm": norm.item(), "tv": tv.item()}


@contextlib.contextmanager
def deterministic_torch(threads: int):
    """Fix the thread count and force deterministic kernels; restore both afterwards."""
    prev_threads = torch.get_num_threads()
    prev_det = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(prev_det)
        torch.set_num_threads(prev_threads)


@dataclass(frozen=True)
class TrainedAutoencoder:
    """Result of :func:`train_autoencoder`."""

    encoder: Encoder
    decoder: Decoder
    losses: np.ndarray
    """(steps,) float64 total loss of each step."""
    final_terms: dict
    """Reconstruction / norm / TV terms of the last step."""


def train_autoencoder(
    tsdfs: np.ndarray,
    cfg: AutoencoderConfig = AutoencoderConfig(),
    *,
    seed: int,
    progress: bool = True,
    weights: np.ndarray | None = None,
) -> TrainedAutoencoder:
    """Train E and D on TSDFs; same seed, config and torch build -> identical weights (bytes).

    Parameters
    ----------
    tsdfs : (N, X, Y, Z) float32 — TSDFs on one :class:`~augkit.shape.grid.GridSpec`, values in [-1, 1].
    cfg : hyper-parameters.
    seed : seeds the weight initialisation and the mini-batch order.
    progress : show a tqdm bar with the running loss.
    weights : (N,) float, optional — relative weight of each TSDF in the reconstruction term
        (e.g. real CAD cars above generated ones, so that they are not drowned out).
    """
    from tqdm import tqdm

    tsdfs = np.asarray(tsdfs, dtype=np.float32)
    if tsdfs.ndim != 4 or len(tsdfs) == 0:
        raise ValueError(f"tsdfs must be (N, X, Y, Z) with N >= 1, got {tsdfs.shape}")
    check_grid_shape(tsdfs.shape[1:])
    if not np.isfinite(tsdfs).all():
        raise ValueError("tsdfs contain NaN or inf")
    if cfg.steps < 1 or cfg.latent_dim < 1 or cfg.batch_size < 1:
        raise ValueError(f"steps, latent_dim and batch_size must be >= 1, got {cfg}")
    with deterministic_torch(cfg.threads):
        torch.manual_seed(seed)
        gen = torch.Generator().manual_seed(seed)
        shape = tuple(int(s) for s in tsdfs.shape[1:])
        encoder, decoder = Encoder(shape, cfg.latent_dim), Decoder(shape, cfg.latent_dim, cfg.decoder)
        if decoder.template is not None:
            decoder.init_template(torch.from_numpy(tsdfs).unsqueeze(1))
        params = list(encoder.parameters()) + list(decoder.parameters())
        opt = torch.optim.Adam(params, lr=cfg.lr)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.steps, eta_min=0.05 * cfg.lr)
        data = torch.from_numpy(tsdfs).unsqueeze(1)
        n, bs = len(data), min(cfg.batch_size, len(data))
        if weights is None:
            sw = None
        else:
            sw = torch.as_tensor(np.asarray(weights, dtype=np.float32))
            if sw.shape != (n,) or not torch.isfinite(sw).all() or (sw <= 0).any():
                raise ValueError(f"weights must be (N,) = ({n},) positive finite numbers")
        losses = np.empty(cfg.steps)
        perm, pos = torch.randperm(n, generator=gen), 0
        bar = tqdm(range(cfg.steps), desc="train autoencoder", unit="step", disable=not progress, leave=False)
        terms: dict = {}
        for step in bar:
            if pos + bs > n:
                perm, pos = torch.randperm(n, generator=gen), 0
            idx = perm[pos : pos + bs]
            pos += bs
            loss, terms = tsdf_loss(encoder, decoder, data[idx], cfg, None if sw is None else sw[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            losses[step] = loss.item()
            if step % 10 == 0:
                bar.set_postfix(loss=f"{losses[step]:.4f}", rec=f"{terms['rec']:.4f}")
        bar.close()
    encoder.eval()
    decoder.eval()
    return TrainedAutoencoder(encoder, decoder, losses, terms)


def encode(encoder: Encoder, tsdfs: np.ndarray, threads: int = 2) -> np.ndarray:
    """(N, X, Y, Z) TSDFs -> (N, d) float64 unit latents."""
    with deterministic_torch(threads), torch.no_grad():
        z = encoder(torch.from_numpy(np.asarray(tsdfs, dtype=np.float32)).unsqueeze(1))
        return project_to_sphere(z).double().numpy()


def decode(decoder: Decoder, latents: np.ndarray, threads: int = 2, batch: int = 64) -> np.ndarray:
    """(N, d) latents (projected onto the sphere first) -> (N, X, Y, Z) float32 TSDFs."""
    latents = np.atleast_2d(np.asarray(latents, dtype=np.float32))
    out = []
    with deterministic_torch(threads), torch.no_grad():
        for s in range(0, len(latents), batch):
            z = project_to_sphere(torch.from_numpy(latents[s : s + batch]))
            out.append(decoder(z)[:, 0].numpy())
    return np.concatenate(out, axis=0)


def fit_latents(
    decoder: Decoder, tsdfs: np.ndarray, init: np.ndarray, steps: int = 100, lr: float = 0.05, threads: int = 2
) -> np.ndarray:
    """Refine latents by gradient descent on ``mean|D(z / |z|) - phi|`` with the decoder frozen.

    The analysis-by-synthesis counterpart of :func:`encode` (ROI-10D labels KITTI cars by a
    search in the latent space, not with the encoder). Deterministic.

    Parameters
    ----------
    tsdfs : (N, X, Y, Z) target TSDFs.
    init : (N, d) starting latents (e.g. the encoder's).

    Returns
    -------
    (N, d) float64 unit latents.
    """
    target = torch.from_numpy(np.asarray(tsdfs, dtype=np.float32)).unsqueeze(1)
    with deterministic_torch(threads):
        z = torch.tensor(np.asarray(init, dtype=np.float32), requires_grad=True)
        opt = torch.optim.Adam([z], lr=lr)
        for p in decoder.parameters():
            p.requires_grad_(False)
        try:
            for _ in range(steps):
                loss = (decoder(project_to_sphere(z)) - target).abs().mean(dim=(1, 2, 3, 4)).sum()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
        finally:
            for p in decoder.parameters():
                p.requires_grad_(True)
        return project_to_sphere(z.detach()).double().numpy()


def state_to_arrays(module: nn.Module, prefix: str) -> dict[str, np.ndarray]:
    """A module's weights as float32 numpy arrays keyed ``prefix + name`` (for a pickle-free .npz)."""
    return {prefix + k: v.detach().cpu().numpy().astype(np.float32) for k, v in module.state_dict().items()}


def arrays_to_state(module: nn.Module, arrays: dict[str, np.ndarray], prefix: str) -> nn.Module:
    """Load weights written by :func:`state_to_arrays` into ``module``; raise KeyError/ValueError on mismatch."""
    state = {k[len(prefix) :]: torch.from_numpy(np.array(v)) for k, v in arrays.items() if k.startswith(prefix)}
    module.load_state_dict(state, strict=True)
    module.eval()
    return module
