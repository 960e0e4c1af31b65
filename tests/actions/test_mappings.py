"""The action -> excitation mappings: numbers against their formulas, carried by every representation."""

import json
import math

import numpy as np
import pytest

from mshuman.actions import (
    EXCITATION_MAPPINGS,
    MuscleActions,
    SarActions,
    SynergyActions,
    excitation_from_action,
    fit_latent,
    load_representation,
    make_representation,
    read_meta,
)
from mshuman.actions.base import META_FILE
from mshuman.errors import MshumanError


def _sigmoid(a):
    return 1.0 / (1.0 + math.exp(-5.0 * (a - 0.5)))


@pytest.mark.parametrize("a", [-1.0, -0.3, 0.0, 0.5, 0.8, 1.0])
def test_mappings_against_their_formulas(a):
    assert excitation_from_action(np.array([a]), "affine")[0] == pytest.approx((a + 1) / 2)
    assert excitation_from_action(np.array([a]), "sigmoid")[0] == pytest.approx(_sigmoid(a))


def test_sigmoid_keeps_a_zero_action_nearly_silent_and_clips_outside_the_box():
    u = excitation_from_action(np.array([0.0, -1.0, 1.0, -7.0, 9.0]), "sigmoid")
    assert u[0] == pytest.approx(0.0759, abs=1e-4)  # a = 0: 7.6 % excitation, not the affine 50 %
    assert u[1] == pytest.approx(_sigmoid(-1.0)) and u[1] < 1e-3
    assert u[2] == pytest.approx(_sigmoid(1.0)) and u[2] == pytest.approx(0.924, abs=1e-3)
    assert u[3] == u[1] and u[4] == u[2]  # actions outside [-1, 1] are clipped first
    aff = excitation_from_action(np.array([-3.0, 3.0]), "affine")
    assert aff.tolist() == [0.0, 1.0]
    with pytest.raises(MshumanError, match="unknown excitation mapping 'tanh'.*affine, sigmoid"):
        excitation_from_action(np.zeros(2), "tanh")
    assert EXCITATION_MAPPINGS == ("affine", "sigmoid")


@pytest.mark.parametrize("mapping", EXCITATION_MAPPINGS)
def test_representations_apply_and_save_their_mapping(mapping, stand_in, tmp_path):
    rng = np.random.default_rng(0)
    x = np.clip(rng.uniform(0.2, 0.8, (400, 3)) @ rng.uniform(0, 1, (3, stand_in.n_muscles)) / 3, 0, 1)
    latent = fit_latent(x, "pca-ica", dim=3)
    a = rng.uniform(-1, 1, (5, stand_in.n_muscles))
    muscles = MuscleActions(stand_in, mapping=mapping)
    assert np.allclose(muscles.decode(a), excitation_from_action(a, mapping))
    syn = SynergyActions(stand_in, mapping=mapping)
    c = rng.uniform(-1, 1, (5, syn.dim))
    assert np.allclose(syn.decode(c), syn.f_c(excitation_from_action(c, mapping)))
    sar = SarActions(stand_in, latent, phi=0.66, mapping=mapping)
    z = rng.uniform(-1, 1, (5, sar.dim))
    assert np.allclose(sar.decode(z), np.clip(0.66 * latent.decode(z[:, :3])
                                              + 0.34 * excitation_from_action(z[:, 3:], mapping), 0, 1))
    for kind, rep in (("muscles", muscles), ("synergy", syn), ("sar", sar)):
        path = rep.save(tmp_path / kind)
        assert read_meta(path)["mapping"] == mapping
        again = load_representation(stand_in, path)
        assert again.mapping == mapping
        b = rng.uniform(-1, 1, (4, rep.dim))
        assert np.allclose(again.decode(b), rep.decode(b))
    lat = make_representation(stand_in, "latent", latent=latent, mapping=mapping)
    assert lat.mapping is None  # the fitted decoder is the latent representation's mapping


def test_a_saved_representation_without_its_mapping_is_refused_by_name(stand_in, tmp_path):
    path = MuscleActions(stand_in, mapping="sigmoid").save(tmp_path / "old")
    meta = json.loads((path / META_FILE).read_text())
    del meta["mapping"]
    (path / META_FILE).write_text(json.dumps(meta))
    with pytest.raises(MshumanError, match="representation.json has no 'mapping'"):
        load_representation(stand_in, path)  # never guessed: affine and sigmoid act differently
    with pytest.raises(MshumanError, match="unknown excitation mapping"):
        MuscleActions(stand_in, mapping="linear")
