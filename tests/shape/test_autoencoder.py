"""The TSDF autoencoder: shapes, the loss terms, bitwise-deterministic training, bad input."""

import numpy as np
import pytest
import torch

from augkit.shape import autoencoder as ae

from ._space_helpers import SMALL_GRID, car_family

CFG = ae.AutoencoderConfig(steps=4, batch_size=8)


@pytest.fixture(scope="module")
def tsdfs():
    return car_family(SMALL_GRID, n=8)[0]


def weight_bytes(trained):
    return b"".join(v.numpy().tobytes() for m in (trained.encoder, trained.decoder) for v in m.state_dict().values())


def test_shapes_and_unit_latents(tsdfs):
    enc, dec = ae.Encoder(SMALL_GRID.shape, 6), ae.Decoder(SMALL_GRID.shape, 6)
    z = ae.encode(enc, tsdfs)
    assert z.shape == (8, 6)
    np.testing.assert_allclose(np.linalg.norm(z, axis=1), 1.0, rtol=1e-6)
    out = ae.decode(dec, z)
    assert out.shape == (8, *SMALL_GRID.shape) and out.dtype == np.float32
    assert np.abs(out).max() <= 1.0  # tanh output is in the TSDF range
    # The decoder projects onto the sphere itself: scaling a latent changes nothing.
    np.testing.assert_allclose(ae.decode(dec, 3.0 * z[:2]), out[:2], atol=1e-5)


def test_loss_terms():
    x = torch.zeros(2, 1, 16, 16, 16)
    assert ae.total_variation(x + 0.3).item() == 0.0
    ramp = torch.arange(16.0).view(1, 1, 16, 1, 1).expand(2, 1, 16, 16, 16) / 16
    # Mean |forward difference| along x is 1/16 (only x varies).
    assert ae.total_variation(ramp).item() == pytest.approx(1 / 16)
    z = ae.project_to_sphere(torch.tensor([[3.0, 4.0], [0.0, -2.0]]))
    np.testing.assert_allclose(z.numpy(), [[0.6, 0.8], [0.0, -1.0]])


def test_training_is_bitwise_deterministic(tsdfs):
    a = ae.train_autoencoder(tsdfs, CFG, seed=3, progress=False)
    b = ae.train_autoencoder(tsdfs, CFG, seed=3, progress=False)
    c = ae.train_autoencoder(tsdfs, CFG, seed=4, progress=False)
    assert weight_bytes(a) == weight_bytes(b)
    assert a.losses.tobytes() == b.losses.tobytes()
    assert weight_bytes(a) != weight_bytes(c)
    # Global torch state is restored afterwards.
    assert not torch.are_deterministic_algorithms_enabled()


def test_training_reduces_the_reconstruction_error(tsdfs):
    r = ae.train_autoencoder(tsdfs, ae.AutoencoderConfig(steps=40, batch_size=8, lr=3e-3), seed=0, progress=False)
    assert r.losses[-5:].mean() < 0.7 * r.losses[:3].mean()
    assert set(r.final_terms) == {"rec", "norm", "tv"}


def test_bad_input():
    with pytest.raises(ValueError, match="multiples of 16"):
        ae.train_autoencoder(np.zeros((2, 24, 16, 16), np.float32), CFG, seed=0, progress=False)
    with pytest.raises(ValueError, match=r"\(N, X, Y, Z\)"):
        ae.train_autoencoder(np.zeros((16, 16, 16), np.float32), CFG, seed=0, progress=False)
    bad = np.zeros((2, 16, 16, 16), np.float32)
    bad[0, 0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        ae.train_autoencoder(bad, CFG, seed=0, progress=False)


def test_decoder_starts_from_the_mean_shape(tsdfs):
    """The upconv decoder's template: before any step, every latent decodes to about the mean TSDF
    (so parts every car has in the same place, such as wheels, are there from the start)."""
    torch.manual_seed(0)
    dec = ae.Decoder(SMALL_GRID.shape, 6)
    dec.init_template(torch.from_numpy(tsdfs).unsqueeze(1))
    out = ae.decode(dec, np.random.default_rng(0).standard_normal((4, 6)))
    mean = np.clip(tsdfs.mean(axis=0), -0.95, 0.95)
    assert np.abs(out - mean).max() < 0.25
    assert ((out < 0) == (mean < 0)).mean() > 0.97
    # The legacy decoder has no template.
    assert ae.Decoder(SMALL_GRID.shape, 6, "deconv").template is None
    with pytest.raises(ValueError, match="decoder kind"):
        ae.Decoder(SMALL_GRID.shape, 6, "pixelshuffle")


def test_band_weight_counts_the_surface_more(tsdfs):
    torch.manual_seed(0)
    enc, dec = ae.Encoder(SMALL_GRID.shape, 6), ae.Decoder(SMALL_GRID.shape, 6)
    phi = torch.from_numpy(tsdfs[:2]).unsqueeze(1)
    plain = ae.tsdf_loss(enc, dec, phi, ae.AutoencoderConfig(w_band=0.0, w_tv=0.0, w_norm=0.0))[1]["rec"]
    with torch.no_grad():
        err = (dec(ae.project_to_sphere(enc(phi))) - phi).abs()
    band = phi.abs() < 0.999
    w = 1 + 4.0 * band.float()
    expect = (err * w / w.mean(dim=(1, 2, 3, 4), keepdim=True)).mean().item()
    got = ae.tsdf_loss(enc, dec, phi, ae.AutoencoderConfig(w_band=4.0, w_tv=0.0, w_norm=0.0))[1]["rec"]
    assert got == pytest.approx(expect, rel=1e-5) and got != pytest.approx(plain, rel=1e-3)


def test_sample_weights_are_checked(tsdfs):
    with pytest.raises(ValueError, match="weights must be"):
        ae.train_autoencoder(tsdfs, CFG, seed=0, progress=False, weights=np.ones(3))
    with pytest.raises(ValueError, match="weights must be"):
        ae.train_autoencoder(tsdfs, CFG, seed=0, progress=False, weights=-np.ones(len(tsdfs)))
