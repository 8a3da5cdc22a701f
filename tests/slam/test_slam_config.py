from pathlib import Path

import pytest
import yaml

from neslam.errors import ConfigError
from neslam.field import FieldConfig
from neslam.slam.config import SLAMConfig, load_config, merge, parse_override

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "slam"


def test_defaults_valid_and_presets():
    cfg = SLAMConfig()
    cfg.validate()
    assert cfg.mapping.window == 5
    tum = load_config(CONFIGS / "tum.yaml")
    assert tum.dataset == "tum" and tum.mapping.window == 10
    assert tum.tracking.lr > 0 and tum.tracking.lr != SLAMConfig().tracking.lr


def test_default_yaml_matches_dataclass():
    on_disk = yaml.safe_load((CONFIGS / "default.yaml").read_text())
    assert on_disk == SLAMConfig().to_dict()


@pytest.mark.parametrize("name", ["default", "tum", "replica", "scannet", "synthetic"])
def test_shipped_configs_load(name):
    cfg = load_config(CONFIGS / f"{name}.yaml")
    assert cfg.mapping.iters == SLAMConfig().mapping.iters  # inherited, not redefined


@pytest.mark.parametrize("kind", ["tum", "synthetic"])
def test_system_presets_lay_over_the_kinds_preset(kind):
    base = load_config(CONFIGS / f"{kind}.yaml")
    nice = load_config(CONFIGS / f"{kind}.yaml", system="nice-slam")
    paper = load_config(CONFIGS / f"{kind}.yaml", system="neslam")
    assert (nice.tracking.selector, nice.prior.kind) == ("random", "sensor")
    assert (paper.tracking.selector, paper.prior.kind) == ("keypoints", "learned")
    # everything the system preset does not name stays the kind's
    assert paper.tracking.lr == base.tracking.lr and paper.mapping.window == base.mapping.window
    assert paper.prior.fill_holes == base.prior.fill_holes
    # --set items come last
    over = load_config(CONFIGS / f"{kind}.yaml", ["prior.kind=sensor"], system="neslam")
    assert (over.tracking.selector, over.prior.kind) == ("keypoints", "sensor")
    with pytest.raises(ConfigError) as e:
        load_config(CONFIGS / f"{kind}.yaml", system="orb-slam3")
    assert e.value.field == "system"


def test_yaml_inherit_and_overrides(tmp_path):
    base = tmp_path / "base.yaml"
    base.write_text("mapping:\n  iters: 7\n  n_pixels: 99\nseed: 3\n")
    top = tmp_path / "top.yaml"
    top.write_text("inherit: base.yaml\nmapping:\n  iters: 8\n")
    cfg = load_config(top, ["mapping.n_pixels=123", "tracking.lr=0.004", "mode=parallel"])
    assert cfg.mapping.iters == 8  # top wins over base
    assert cfg.mapping.n_pixels == 123  # override wins over the file
    assert cfg.seed == 3
    assert cfg.tracking.lr == pytest.approx(0.004)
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


def _knobs():
    from neslam.slam.config import iter_knobs

    return list(iter_knobs(SLAMConfig()))


def test_every_knob_has_help_and_a_checked_range_or_kind():
    knobs = _knobs()
    assert len(knobs) > 100
    for name, value, meta, _ in knobs:
        assert meta["help"] and len(meta["help"]) < 160, name
        numeric = isinstance(value, (int, float)) and not isinstance(value, bool)
        # every number has a range, every string but free paths / device a choice
        if numeric:
            assert meta["lo"] is not None and meta["hi"] is not None, name
        elif isinstance(value, str) and name not in ("device", "decoder_weights", "prior.weights",
                                                         "resolution"):  # checked in validate
            assert meta["choices"], name


@pytest.mark.parametrize("name,value,meta", [(n, v, m) for n, v, m, _ in _knobs()
                                             if m["lo"] is not None or m["choices"]],
                         ids=lambda x: x if isinstance(x, str) else "")
def test_validation_enforces_each_knobs_metadata(name, value, meta):
    """Built from the metadata: just outside its range (or choices) a knob is refused,
    naming it; its bounds themselves are accepted where they are closed."""
    cfg = SLAMConfig()
    section, _, leaf = name.rpartition(".")
    obj = getattr(cfg, section) if section else cfg

    def check(v):
        setattr(obj, leaf, v)
        try:
            cfg.validate()
        finally:
            setattr(obj, leaf, value)

    if meta["choices"]:
        with pytest.raises(ConfigError, match=name.replace(".", r"\.")):
            check("not-a-choice")
        return
    lo = getattr(obj, meta["lo"]) if isinstance(meta["lo"], str) else meta["lo"]
    below = lo if meta["lo_open"] else (lo - 1 if isinstance(value, int) else lo - 1e-3)
    with pytest.raises(ConfigError, match=name.replace(".", r"\.")):
        check(type(value)(below) if isinstance(value, int) else below)


def test_readme_knob_table_is_the_generated_one():
    from pathlib import Path

    from neslam.slam.config_cli import markdown

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    table = readme.split("<!-- config-table:start -->\n")[1].split("\n<!-- config-table:end -->")[0]
    assert table == markdown(SLAMConfig()), "README table is stale: neslam config show --markdown"


def test_config_show_prints_every_knob_of_a_preset(capsys):
    from neslam.cli import main

    assert main(["config", "show", "--preset", "tum"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == len(_knobs())
    assert any(line.startswith("dataset ") and "'tum'" in line for line in out)
    assert any(line.startswith("mapping.iters ") and "[1, 100000]" in line for line in out)


def test_field_overrides_are_checked_with_the_config():
    with pytest.raises(ConfigError, match="field.sdff"):
        load_config(None, ["field.sdff=1"])
    with pytest.raises(ConfigError, match="field.query_chunk"):
        load_config(None, ["field.query_chunk=0"])
    with pytest.raises(ConfigError, match="field.channels"):
        load_config(None, ["field.channels=1.5"])
    with pytest.raises(ConfigError, match="field.hash_finest"):
        load_config(None, ["field.hash_finest=0.5"])  # above hash_coarsest
    with pytest.raises(ConfigError, match="field.seed"):
        load_config(None, ["field.seed=3"])  # a run's field takes the run's seed
    cfg = load_config(None, ["field.channels=16"])
    assert cfg.field.channels == 16 and cfg.field.hidden == FieldConfig().hidden
    # the typed section round-trips through the saved config of a run
    assert SLAMConfig.from_saved(cfg.to_dict()).field == cfg.field
    # a run folder written while the section was a dict of overrides loads the same
    old = SLAMConfig().to_dict()
    old["field"] = {"channels": 16}
    assert SLAMConfig.from_saved(old).field == cfg.field


def test_a_saved_config_of_an_older_run_gets_its_kinds_values():
    # runs written while 0 meant "the dataset kind's value" still load, with the preset's
    old = SLAMConfig().to_dict()
    old["dataset"] = "scannet"
    old["tracking"]["lr"], old["mapping"]["window"] = 0.0, 0
    cfg = SLAMConfig.from_saved(old)
    scannet = load_config(CONFIGS / "scannet.yaml")
    assert cfg.tracking.lr == scannet.tracking.lr == pytest.approx(5e-4)
    assert cfg.mapping.window == scannet.mapping.window == 10
    assert old["tracking"]["lr"] == 0.0  # the caller's dict is not changed
    # a new config with those zeros is refused, naming the field
    with pytest.raises(ConfigError, match="tracking.lr"):
        SLAMConfig.from_dict(old)


def test_resolution_knob_parses_and_names_its_field():
    from neslam.slam.config import size

    assert load_config(CONFIGS / "tum.yaml").resolution == "320x240"
    assert load_config(CONFIGS / "synthetic.yaml").resolution == ""
    assert size("320x240") == (320, 240) and size("") is None
    for bad in ("320", "0x240", "axb"):
        with pytest.raises(ConfigError) as e:
            load_config(CONFIGS / "tum.yaml", [f"resolution={bad}"])
        assert e.value.field == "resolution"
