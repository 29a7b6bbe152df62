"""Tests of sspe.config: the variant table, presets, overrides and the dict round trip."""

import dataclasses
import json

import pytest

from sspe import config as C

# DESIGN.md's table, written out independently of sspe.config.VARIANTS:
# name: (pose head, pairs, aggregator, triplet, erase fraction)
TABLE_2 = {
    "SSPE-m": (True, False, "max", False, (0.1, 0.3)),
    "SSPE-r": (True, False, "max", False, (0.3, 0.9)),
    "SSPE-rp": (True, False, "mean", False, (0.3, 0.9)),
    "SSPE-lc": (True, True, "mean", False, (0.3, 0.9)),
    "SSPE-ours": (True, True, "mean", True, (0.3, 0.9)),
    "PVNet": (False, False, "mean", False, (0.3, 0.9)),
}


def test_variant_table_names():
    assert list(C.VARIANTS) == list(TABLE_2)


@pytest.mark.parametrize("name", list(TABLE_2))
def test_variant_settings_match_table_2(name):
    head, pairs, agg, triplet, erase = TABLE_2[name]
    cfg = C.variant(name)
    assert cfg.variant == name and cfg.preset == "paper"
    assert cfg.model.pose_head is head
    assert cfg.augment.erase_fraction == erase
    assert cfg.loss.lambda_t == (0.1 if triplet else 0.0)
    assert cfg.loss.lambda_p == (0.01 if head else 0.0)
    assert cfg.loss.lambda_s == 1.0 and cfg.loss.lambda_k == 1.0 and cfg.loss.margin == 0.1
    if head:
        assert cfg.model.pairwise is pairs and cfg.model.aggregator == agg


def test_paper_preset_values():
    cfg = C.variant("SSPE-ours")
    assert cfg.train.input_size == (480, 640)
    assert cfg.train.batch_size == 32 and cfg.train.epochs == 300
    assert cfg.train.lr == 1e-3 and cfg.train.lr_milestones == (0.5, 0.75, 0.9) and cfg.train.lr_gamma == 0.1
    assert cfg.model.base_channels == 64 and cfg.model.n_keypoints == 9 and cfg.model.m_vectors == 200
    assert cfg.model.local_widths == (128, 128, 128) and cfg.model.global_widths == (512, 256)


def test_presets_scale():
    tiny, cpu, paper = (C.preset(p) for p in ("tiny", "cpu", "paper"))
    assert tiny.train.input_size == (64, 64) and tiny.model.base_channels == 16
    assert tiny.train.max_steps is not None
    assert cpu.train.input_size == (128, 128) and cpu.model.base_channels == 32
    assert paper.train.input_size[0] * paper.train.input_size[1] > cpu.train.input_size[0] ** 2
    # a preset changes the scale only, never the variant's settings
    for cfg in (tiny, cpu):
        assert cfg.model.pairwise == paper.model.pairwise and cfg.loss == paper.loss


def test_overrides_dotted_and_nested():
    a = C.make_config("SSPE-r", "tiny", **{"train.batch_size": 4, "loss.mining": "random"})
    b = C.make_config("SSPE-r", "tiny", train={"batch_size": 4}, loss={"mining": "random"})
    assert a == b and a.train.batch_size == 4 and a.loss.mining == "random"
    assert a.model.aggregator == "max"  # the variant survives the overrides
    c = C.make_config("SSPE-ours", "tiny", **{"train.input_size": [32, 48]})
    assert c.train.input_size == (32, 48)


def test_overrides_after_variant():
    cfg = C.make_config("SSPE-ours", "tiny", **{"loss.lambda_t": 0.5})
    assert cfg.loss.lambda_t == 0.5


def test_round_trip_json():
    for name in C.VARIANTS:
        cfg = C.make_config(name, "cpu", **{"model.pretrained": "/tmp/w.pth"})
        text = json.dumps(cfg.to_dict())
        back = C.Config.from_dict(json.loads(text))
        assert back == cfg
        assert isinstance(back.train.input_size, tuple)


def test_configs_are_frozen():
    cfg = C.preset("tiny")
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.train.batch_size = 3


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: C.make_config("SSPE-x"), "valid variants: .*SSPE-ours"),
        (lambda: C.make_config("SSPE-ours", "huge"), "valid presets: .*cpu"),
        (lambda: C.make_config("SSPE-ours", **{"train.batchsize": 2}), "valid fields: .*batch_size"),
        (lambda: C.make_config("SSPE-ours", **{"optim.lr": 2}), "unknown override"),
        (lambda: C.make_config("SSPE-ours", **{"model.aggregator": "sum"}), "model.aggregator"),
        (lambda: C.make_config("SSPE-ours", **{"model.m_vectors": 201}), "even model.m_vectors"),
        (lambda: C.make_config("SSPE-ours", **{"loss.lambda_p": -1.0}), "loss.lambda_p"),
        (lambda: C.make_config("SSPE-ours", **{"augment.erase_fraction": (0.9, 0.3)}), "erase_fraction"),
        (lambda: C.make_config("SSPE-ours", **{"train.lr_milestones": (0.9, 0.5)}), "lr_milestones"),
        (lambda: C.make_config("SSPE-ours", **{"augment.pose_update": "homography"}), "augment.pose_update"),
        (lambda: C.variant("pvnet"), "valid variants"),
        (lambda: C.Config.from_dict({"model": {"width": 3}}), "valid fields"),
        (lambda: C.Config.from_dict({"extra": 1}), "valid keys"),
    ],
)
def test_bad_inputs(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_no_branch_on_variant_name():
    """Renaming a row gives the same settings: apply_variant reads the row, not the name."""
    row = C.VARIANTS["SSPE-lc"]
    C.VARIANTS["renamed"] = row
    try:
        a = C.make_config("renamed", "tiny")
        b = C.make_config("SSPE-lc", "tiny")
        assert dataclasses.replace(a, variant="SSPE-lc") == b
    finally:
        del C.VARIANTS["renamed"]


def test_input_policy_and_training_fields():
    tiny, cpu, paper = (C.preset(p) for p in ("tiny", "cpu", "paper"))
    assert paper.train.crop == "full" and tiny.train.crop == cpu.train.crop == "object"
    assert paper.train.max_steps is None  # the paper's schedule runs its 300 epochs
    assert cpu.train.max_steps * cpu.train.batch_size >= 10 * 1000  # ~10+ epochs of ~1000 instances
    for cfg in (tiny, cpu, paper):
        assert cfg.train.split == "train" and 1 <= cfg.train.crop_margin and 0 <= cfg.train.full_view_prob <= 1
    cfg = C.make_config("PVNet", "cpu", **{"train.crop": "full", "train.split": "train_pbr", "train.seed": 3})
    assert (cfg.train.crop, cfg.train.split, cfg.train.seed) == ("full", "train_pbr", 3)
    assert C.Config.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


@pytest.mark.parametrize(
    "override, match",
    [
        ({"train.crop": "box"}, "train.crop"),
        ({"train.crop_margin": 0.5}, "train.crop_margin"),
        ({"train.full_view_prob": 1.5}, "train.full_view_prob"),
        ({"train.min_visib_fract": -0.1}, "train.min_visib_fract"),
        ({"train.seed": -1}, "train.seed"),
        ({"train.seed": 1.5}, "train.seed"),
        ({"train.split": ""}, "train.split"),
        ({"train.ckpt_every": 0}, "train.ckpt_every"),
        ({"train.warmup_steps": -1}, "expected train.warmup_steps an int >= 0"),
        ({"train.warmup_steps": 2.5}, "expected train.warmup_steps an int, got 2.5"),
        ({"train.augment_after_steps": -5}, "expected train.augment_after_steps an int >= 0"),
        ({"train.pose_after_steps": True}, "expected train.pose_after_steps an int, got True"),
        ({"train.eval_every": -1}, "expected train.eval_every an int >= 0"),
        ({"train.eval_images": 0}, "expected train.eval_images a positive int, got 0"),
        ({"train.cache_images": 1}, "expected train.cache_images true or false, got 1"),
        ({"train.eval_split": ""}, "expected train.eval_split a non-empty str"),
    ],
)
def test_bad_training_fields(override, match):
    with pytest.raises(ValueError, match=match):
        C.make_config("SSPE-ours", "tiny", **override)


def test_direct_construction_checks_the_recipe_fields():
    with pytest.raises(ValueError, match="expected train.cache_images a bool, got 1"):
        C.TrainConfig(cache_images=1)
    with pytest.raises(ValueError, match="expected train.warmup_steps an int >= 0"):
        C.TrainConfig(warmup_steps=True)


def test_recipe_options_are_off_in_the_paper_tiny_and_cpu_presets():
    for name in ("paper", "tiny", "cpu"):
        tc = C.preset(name).train
        assert (tc.warmup_steps, tc.augment_after_steps, tc.pose_after_steps, tc.eval_every) == (0, 0, 0, 0)
        assert tc.cache_images is False


def test_cpu_e2e_preset_is_the_shipped_models_recipe():
    cfg = C.preset("cpu-e2e")
    tc = cfg.train
    assert tc.input_size == (64, 64) and cfg.model.base_channels == 32 and tc.crop == "object"
    assert tc.lr == 1e-3 and tc.warmup_steps > 0 and tc.augment_after_steps > 0 and tc.cache_images
    assert tc.pose_after_steps >= tc.augment_after_steps and tc.eval_every > 0 and tc.eval_split == "test_lm"
    assert cfg.loss == dataclasses.replace(C.preset("paper").loss, pose_unit_mm=1000.0)  # metres, the code's
    assert cfg.augment == C.preset("paper").augment  # the variant's
    assert tc.first_pass_size == (256, 256) and C.preset("cpu").train.first_pass_size is None
    with pytest.raises(ValueError, match="first_pass_size"):
        C.make_config("SSPE-ours", "cpu-e2e", **{"train.first_pass_size": (64,)})
    assert "holepuncher_SSPE-ours.pt" in C.__doc__.split("* ``cpu-e2e``")[1].split("* ``tiny``")[0]


# --------------------------------------------------------------------------- typed overrides (issue 13, item 7)
@pytest.mark.parametrize(
    "key, text, expected",
    [
        ("train.lr", "1e-3", 0.001),
        ("train.lr", "1", 1.0),  # an int for a float field becomes a float
        ("train.batch_size", "16", 16),
        ("train.amp", "false", False),
        ("train.max_steps", "null", None),
        ("train.input_size", "[96, 128]", (96, 128)),
        ("augment.rotate_deg", "[-20, 20]", (-20.0, 20.0)),
        ("loss.mining", "random", "random"),  # a str field takes the bare text
        ("loss.mining", '"random"', "random"),
        ("train.split", "123", "123"),
        ("model.pretrained", "/w.pth", "/w.pth"),
        ("model.pretrained", "null", None),
    ],
)
def test_parse_override_follows_the_field_types(key, text, expected):
    value = C.parse_override(key, text)
    assert value == expected and type(value) is type(expected)
    assert C.make_config("SSPE-ours", "tiny", **{key: value}) == C.make_config("SSPE-ours", "tiny", **{key: expected})


@pytest.mark.parametrize(
    "key, text, match",
    [
        ("train.batch_size", "true", "expected train.batch_size an int, got True"),
        ("train.batch_size", "4.0", "expected train.batch_size an int, got 4.0"),
        ("train.amp", '"no"', "expected train.amp true or false, got 'no'"),
        ("train.amp", "1", "expected train.amp true or false, got 1"),
        ("train.lr", "Infinity", "expected train.lr a finite number, got inf"),
        ("train.lr", "NaN", "expected train.lr a finite number, got nan"),
        ("train.lr", "abc", "expected train.lr a finite number, got 'abc'"),
        ("train.lr", "true", "expected train.lr a finite number, got True"),
        ("train.input_size", "[96.5, 96]", r"expected train.input_size a list of ints, got \[96.5, 96\]"),
        ("train.input_size", "96", "expected train.input_size a list, got 96"),
        ("train.max_steps", "2.5", "expected train.max_steps an int or null, got 2.5"),
        ("train.batchsize", "4", "valid fields: .*batch_size"),
        ("optim.lr", "1", "unknown override 'optim.lr'"),
    ],
)
def test_parse_override_refuses_other_types(key, text, match):
    with pytest.raises(ValueError, match=match):
        C.parse_override(key, text)


def test_config_dicts_are_checked_against_the_field_types():
    with pytest.raises(ValueError, match="expected train.batch_size an int, got True"):
        C.make_config("SSPE-ours", "tiny", **{"train.batch_size": True})
    with pytest.raises(ValueError, match="expected loss.margin a finite number, got inf"):
        C.Config.from_dict({"loss": {"margin": float("inf")}})
    cfg = C.Config.from_dict({"train": {"lr": 1, "input_size": [64, 64]}})
    assert cfg.train.lr == 1.0 and type(cfg.train.lr) is float and cfg.train.input_size == (64, 64)


# --------------------------------------------------------------------------- named heads (issue 32)
def test_the_pixel_head_is_the_librarys_default_and_the_keypoint_head_its_winner():
    default = C.preset("paper")
    assert C.make_config("SSPE-ours", "paper", **C.flat_config(C.HEADS["pixels"])) == default
    kp = C.make_config("SSPE-ours", "paper", **C.flat_config(C.HEADS["keypoints"]))
    assert (kp.model.translation, kp.model.keypoint_inputs, kp.loss.pose_split) == ("keypoints", True, True)
    assert kp.model.votes and not default.model.votes
    # the same head from the command line's --set items
    sets = C.parse_overrides(["model.translation=keypoints", "model.keypoint_inputs=true", "loss.pose_split=true"])
    assert C.make_config("SSPE-ours", "paper", **sets) == kp


def test_flat_config_keys_sections_as_set_names_them():
    assert C.flat_config({"model": {"a": 1}, "loss": {"b": 2}, "variant": "x"}) == {"model.a": 1, "loss.b": 2}
