from pathlib import Path

import pytest
import yaml

from neslam.errors import ConfigError
from neslam.slam.config import SLAMConfig, load_config, merge, parse_override

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "slam"


def test_defaults_valid_and_presets():
    cfg = SLAMConfig()
    cfg.validate()
    assert cfg.window() == 5
    tum = load_config(CONFIGS / "tum.yaml")
    assert tum.dataset == "tum" and tum.window() == 10
    assert tum.tracking_lr() > 0 and tum.tracking_lr() != SLAMConfig().tracking_lr()


def test_default_yaml_matches_dataclass():
    on_disk = yaml.safe_load((CONFIGS / "default.yaml").read_text())
    assert on_disk == SLAMConfig().to_dict()


@pytest.mark.parametrize("name", ["default", "tum", "replica", "scannet", "synthetic"])
def test_shipped_configs_load(name):
    cfg = load_config(CONFIGS / f"{name}.yaml")
    assert cfg.mapping.iters == SLAMConfig().mapping.iters  # inherited, not redefined


def test_yaml_inherit_and_overrides(tmp_path):
    base = tmp_path / "base.yaml"
    base.write_text("mapping:\n  iters: 7\n  n_pixels: 99\nseed: 3\n")
    top = tmp_path / "top.yaml"
    top.write_text("inherit: base.yaml\nmapping:\n  iters: 8\n")
    cfg = load_config(top, ["mapping.n_pixels=123", "tracking.lr=0.004", "mode=parallel"])
    assert cfg.mapping.iters == 8  # top wins over base
    assert cfg.mapping.n_pixels == 123  # override wins over the file
    assert cfg.seed == 3
    assert cfg.tracking.lr == pytest.approx(0.004) and cfg.tracking_lr() == pytest.approx(0.004)
    assert cfg.mode == "parallel"


def test_parse_override():
    assert parse_override("a.b=3") == ("a.b", 3)
    assert parse_override("a=true") == ("a", True)
    assert parse_override("a=cuda") == ("a", "cuda")
    with pytest.raises(ConfigError):
        parse_override("novalue")
    assert merge({"a": {"b": 1, "c": 2}}, {"a": {"b": 5}}) == {"a": {"b": 5, "c": 2}}


@pytest.mark.parametrize("item, field", [
    ("mapping.iters=0", "mapping.iters"),
    ("mapping.iterz=3", "mapping.iterz"),
    ("tracking.lr=-1", "tracking.lr"),
    ("render.far=0.05", "render.far"),
    ("mode=fast", "mode"),
    ("mapping.iters=2.5", "mapping.iters"),
    ("mapping_only=3", "mapping_only"),
    ("prior.kind=oracle", "prior.kind"),
    ("render.near=.nan", "render.near"),
    ("mapping.fine_ratio=0.1", "mapping.fine_ratio"),
    ("mapping.lr_beta=-1", "mapping.lr_beta"),
    ("tracking.odometry_points=0", "tracking.odometry_points"),
    ("tracking.odometry_points=1.5", "tracking.odometry_points"),
])
def test_bad_values_name_the_field(item, field):
    with pytest.raises(ConfigError) as e:
        load_config(None, [item])
    assert e.value.field == field
    assert field in str(e.value)


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("mapping: [1, 2\n")
    with pytest.raises(ConfigError, match="invalid YAML"):
        load_config(bad)
    loop = tmp_path / "loop.yaml"
    loop.write_text("inherit: loop.yaml\n")
    with pytest.raises(ConfigError, match="cycle"):
        load_config(loop)
    nested = tmp_path / "nested.yaml"
    nested.write_text("mapping: 3\n")
    with pytest.raises(ConfigError) as e:
        load_config(nested)
    assert e.value.field == "mapping"


def test_exponent_floats_without_a_dot_are_numbers():
    # YAML 1.1 reads 1e-3 as a string; on the command line it is obviously a number
    assert load_config(None, ["tracking.lr=1e-3"]).tracking.lr == 1e-3
    with pytest.raises(ConfigError, match="tracking.lr"):
        load_config(None, ["tracking.lr=fast"])
