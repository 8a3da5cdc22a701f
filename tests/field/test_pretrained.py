import dataclasses

import pytest
import torch

from neslam.errors import ConfigError
from neslam.field import WEIGHTS_PATH, FieldConfig, NeuralField
from neslam.field.analytic import Room, training_samples

# Stated in neslam/weights/geometry_decoders.md: near-surface SDF MAE of a grid-only fit.
FIT_ITERS = 40
MAE_NEAR_CM = 1.5

def test_shipped_decoders_load_frozen_and_small():
    assert WEIGHTS_PATH.stat().st_size < 1_000_000
    field = NeuralField(FieldConfig(), torch.tensor([[0.0, 0, 0], [2, 2, 2]]))
    before = [p.clone() for p in field.geometry_decoder_parameters()]
    meta = field.load_pretrained_decoders()
    assert "heldout" in meta
    params = field.geometry_decoder_parameters()
    assert not any(p.requires_grad for p in params)
    assert any(not torch.equal(a, b) for a, b in zip(before, params))
    wrong = NeuralField(dataclasses.replace(FieldConfig(), hidden=16),
                        torch.tensor([[0.0, 0, 0], [2, 2, 2]]))
    with pytest.raises(ConfigError, match="hidden"):
        wrong.load_pretrained_decoders()


def _fit_mae(field, room, iters):
    gen = torch.Generator().manual_seed(7)
    x, s = training_samples(room.sdf, room.bounds(), 20_000, field.cfg.truncation, gen)
    xt, st = training_samples(room.sdf, room.bounds(), 10_000, field.cfg.truncation, gen)
    opt = torch.optim.Adam(field.grid_parameters("fine"), lr=0.02)
    for _ in range(iters):
        i = torch.randint(x.shape[0], (2048,), generator=gen)
        q = field.query(x[i], "fine")
        loss = (q["sdf"] - s[i]).abs().mean() + (q["sdf_mid"] - s[i]).abs().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    with torch.no_grad():
        near = st.abs() < 0.05
        return float((field.sdf(xt[near]) - st[near]).abs().mean()) * 100


def test_grid_only_fit_of_heldout_box_scene():
    # A room with one box: not among the procedural training rooms.
    room = Room((0.3, -0.2, 1.0), (1.1, 0.9, 1.0),
                [("box", {"center": (0.5, 0.0, 0.35), "half": (0.3, 0.25, 0.35)})])
    # no detail hash: this is the decoders' test (at the grids' lr 0.02 the hash overfits)
    field = NeuralField(FieldConfig(detail_levels=0), room.bounds(0.3))
    field.load_pretrained_decoders()
    mae = _fit_mae(field, room, FIT_ITERS)
    assert mae < MAE_NEAR_CM
    # The pretrained decoders are what makes a fit this short work.
    torch.manual_seed(0)
    untrained = NeuralField(FieldConfig(detail_levels=0), room.bounds(0.3))
    for p in untrained.geometry_decoder_parameters():
        p.requires_grad_(False)
    assert _fit_mae(untrained, room, FIT_ITERS) > 1.5 * mae


def test_occupancy_variant_decoders_load():
    path = WEIGHTS_PATH.with_name("geometry_decoders_occupancy.pt")
    assert path.is_file(), f"shipped weights missing: {path}"
    field = NeuralField(FieldConfig(sdf=False), torch.tensor([[0.0, 0, 0], [2, 2, 2]]))
    meta = field.load_pretrained_decoders()
    assert meta["heldout"]["acc_near_pct"] > 80
    sdf_field = NeuralField(FieldConfig(), torch.tensor([[0.0, 0, 0], [2, 2, 2]]))
    with pytest.raises(ConfigError, match="sdf"):
        sdf_field.load_pretrained_decoders(path)
