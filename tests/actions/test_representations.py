"""Every representation: the [-1, 1] box SAC needs, its mapping to [0, 1] excitations, save/load."""

import numpy as np
import pytest

from mshuman.actions import (
    REPRESENTATIONS,
    MuscleActions,
    SarActions,
    fit_latent,
    load_representation,
    make_representation,
    read_meta,
)
from mshuman.errors import MshumanError


def _latent(env, dim=3):
    rng = np.random.default_rng(0)
    x = np.clip(rng.uniform(0.2, 0.8, (400, dim)) @ rng.uniform(0, 1, (dim, env.n_muscles)) / dim, 0, 1)
    return fit_latent(x, "pca-ica", dim=dim)


def test_muscles_is_the_affine_identity(stand_in):
    rep = MuscleActions(stand_in)
    assert rep.action_space.shape == (stand_in.n_muscles,) and rep.action_space.low[0] == -1.0
    a = np.linspace(-1, 1, stand_in.n_muscles)
    rep.step(a)
    assert np.allclose(stand_in.last_action, (a + 1) / 2)
    assert np.allclose(rep.last_excitation, (a + 1) / 2)


def test_sar_blends_latent_and_direct_actions(stand_in):
    latent = _latent(stand_in)
    rep = SarActions(stand_in, latent, phi=0.66)
    assert rep.dim == 3 + stand_in.n_muscles
    rng = np.random.default_rng(1)
    a = rng.uniform(-1, 1, (6, rep.dim))
    expected = 0.66 * latent.decode(a[:, :3]) + 0.34 * (a[:, 3:] + 1) / 2
    assert np.allclose(rep.decode(a), expected)
    assert np.allclose(SarActions(stand_in, latent, phi=1.0).decode(a), latent.decode(a[:, :3]))
    assert np.allclose(SarActions(stand_in, latent, phi=0.0).decode(a), (a[:, 3:] + 1) / 2)
    with pytest.raises(MshumanError, match="phi"):
        SarActions(stand_in, latent, phi=1.5)


@pytest.mark.parametrize("kind", sorted(REPRESENTATIONS))
def test_every_kind_round_trips(kind, stand_in, tmp_path):
    rep = make_representation(stand_in, kind, latent=_latent(stand_in), phi=0.5)
    path = rep.save(tmp_path / kind)
    assert read_meta(path)["kind"] == kind and read_meta(path)["muscle_names"] == stand_in.muscle_names
    loaded = load_representation(stand_in, path)
    a = np.random.default_rng(2).uniform(-1, 1, (10, rep.dim))
    assert type(loaded) is type(rep) and np.allclose(loaded.decode(a), rep.decode(a))
    u = rep.decode(a)
    assert u.shape == (10, stand_in.n_muscles) and u.min() >= 0.0 and u.max() <= 1.0


def test_loading_into_other_muscles_is_refused(stand_in, tmp_path):
    from standin_task import StandInTask

    path = MuscleActions(stand_in).save(tmp_path / "m")
    with pytest.raises(MshumanError, match="differing muscles"):
        load_representation(StandInTask(n_limb=5), path)
    with pytest.raises(MshumanError, match="not a saved action representation"):
        load_representation(stand_in, tmp_path)
    with pytest.raises(MshumanError, match="needs a fitted latent"):
        make_representation(stand_in, "latent")
    with pytest.raises(MshumanError, match="unknown action representation"):
        make_representation(stand_in, "joint-torques")


@pytest.mark.parametrize("kind", sorted(REPRESENTATIONS))
@pytest.mark.parametrize("mapping", ["affine", "sigmoid"])
def test_decode_of_a_tensor_equals_decode_of_the_array(kind, mapping, stand_in):
    """The batched GPU backend decodes torch tensors where they are: the same excitations as NumPy's float64
    decode (to float32 rounding for float32 batches), in the tensor's dtype."""
    import torch

    latent = fit_latent(np.clip(np.random.default_rng(3).uniform(0, 1, (300, stand_in.n_muscles)), 0, 1),
                        "autoencoder", dim=3, max_epochs=3) if kind == "latent" else _latent(stand_in)
    rep = make_representation(stand_in, kind, latent=latent, phi=0.5, mapping=mapping)
    a = np.random.default_rng(4).uniform(-1.2, 1.2, (7, rep.dim))  # beyond the box too: the clipping
    expected = rep.decode(a)
    for dtype, tol in ((torch.float64, 1e-12), (torch.float32, 2e-6)):
        u = rep.decode(torch.as_tensor(a, dtype=dtype))
        assert isinstance(u, torch.Tensor) and u.dtype == dtype and u.shape == expected.shape
        np.testing.assert_allclose(u.numpy(), expected, atol=tol if kind != "latent" else 2e-6)
