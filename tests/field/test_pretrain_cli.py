import argparse
import json

import pytest
import torch

from neslam.errors import ConfigError
from neslam.field import FieldConfig, NeuralField, pretrain


def _args(tmp_path, *extra):
    p = argparse.ArgumentParser()
    pretrain.add_arguments(p)
    return p.parse_args(["--out", str(tmp_path / "dec.pt"), "--scenes", "1", "--iters", "3",
                         "--eval-scenes", "1", "--eval-iters", "2", "--samples", "2000",
                         "--batch", "256", "--json", str(tmp_path / "meta.json"), *extra])


def test_tiny_training_run_writes_loadable_weights(tmp_path, capsys):
    assert pretrain.main(_args(tmp_path)) == 0
    blob = torch.load(tmp_path / "dec.pt", weights_only=True)
    assert blob["signature"] == FieldConfig().decoder_signature()
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert meta["heldout"]["n_near"] > 0 and meta["heldout"]["mae_near_cm"] >= 0
    field = NeuralField(FieldConfig(), torch.tensor([[0.0, 0, 0], [1, 1, 1]]))
    field.load_pretrained_decoders(tmp_path / "dec.pt")
    state = blob["state_dict"]
    assert torch.equal(field.decoders.state_dict()["mid.mlp.head.weight"],
                       state["mid.mlp.head.weight"])
    assert not list(tmp_path.glob("*.tmp"))
    assert "mae_near_cm" in capsys.readouterr().out


def test_bad_arguments_raise_before_writing(tmp_path):
    args = _args(tmp_path)
    args.iters = 0
    with pytest.raises(ConfigError, match="iters"):
        pretrain.main(args)
    assert not (tmp_path / "dec.pt").exists()
