"""The registries at the extension points: built-ins, entries from packages above stp/ (entry points),
explicit `FORMAT:PATH` specs, and errors that list the known names."""

import pytest
import torch
from safetensors.torch import save_file

from stp.checkpoint import save_checkpoint
from stp.errors import CheckpointError, DataError, UserError
from stp.formats import ENCODER_FORMATS, detect_format, load_encoder
from stp.models import OBJECTIVES, create_model, objective_of
from stp.registry import Registry, RegistryError


def test_registry_register_get_names_and_errors():
    registry = Registry("widget")
    registry.register("a", 1)

    @registry.register("b")
    def b():
        return 2

    assert registry.names() == ["a", "b"] and registry.get("b") is b and "a" in registry
    with pytest.raises(RegistryError, match="unknown widget 'c'; known: a, b") as caught:
        registry.get("c")
    assert isinstance(caught.value, UserError) and isinstance(caught.value, KeyError)
    with pytest.raises(ValueError, match="registered twice"):
        registry.register("a", 3)


def test_maskvit_registers_itself_through_entry_points():
    from maskvit.model import MaskViT

    assert set(ENCODER_FORMATS.names()) == {"project", "stp-pth", "mae-pth", "timm", "random", "maskvit",
                                            "timm-model", "r3m", "vc1", "mvp", "python"}
    assert OBJECTIVES.get("maskvit").constructor is MaskViT and not OBJECTIVES.get("maskvit").vit_named
    assert objective_of(create_model("mae_vit_tiny_patch16", img_size=32, depth=1, decoder_depth=1)) == "mae"
    with pytest.raises(ValueError, match=r"expected \[mae_\|stp_\|state_\]vit_"):
        create_model("maskvit_vit_tiny_patch16")  # MaskViT has its own config, not a ViT name


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """One file of every built-in ViT format, from the same tiny STP model."""
    root = tmp_path_factory.mktemp("formats")
    torch.manual_seed(0)
    model = create_model("stp_vit_tiny_patch16", img_size=32, depth=2, decoder_depth=1)
    state = model.state_dict()
    encoder_only = {k: v for k, v in state.items() if not k.startswith(("decoder", "mask_token"))}
    torch.save({"model": state, "epoch": 3}, root / "released.pth")
    torch.save({"model": encoder_only}, root / "mae.pth")
    torch.save(encoder_only, root / "timm.pth")
    save_file({k: v.contiguous() for k, v in encoder_only.items()}, root / "timm.safetensors")
    return {
        "project": save_checkpoint(root / "project", model, objective="stp"),
        "stp-pth": root / "released.pth",
        "mae-pth": root / "mae.pth",
        "timm": root / "timm.pth",
        "timm ": root / "timm.safetensors",
    }


def test_each_builtin_format_is_detected_and_loads_the_same_encoder(files):
    reference = load_encoder(files["project"])
    for name, path in files.items():
        assert detect_format(path).name == name.strip()
        encoder = load_encoder(path)
        x = torch.randn(2, 3, 32, 32)
        assert torch.allclose(encoder(x), reference(x), atol=1e-6), name


def test_explicit_format_spec(files):
    """FORMAT:PATH names the format instead of detecting it; a wrong one says what is wrong."""
    assert load_encoder(f"timm:{files['mae-pth']}").fingerprint == load_encoder(files["mae-pth"]).fingerprint
    assert load_encoder("random:vit_tiny_patch16:48").image_size == 48
    assert load_encoder("random:vit_tiny_patch16", image_size=32).image_size == 32
    assert load_encoder("random:vit_tiny_patch16:64", image_size=32).image_size == 64  # the spec's size wins
    with pytest.raises(CheckpointError, match="expected random:ARCH"):
        load_encoder("random:vit_tiny_patch16:big")
    with pytest.raises(CheckpointError, match="not a project checkpoint"):
        load_encoder(f"project:{files['timm']}")


def test_suite_registry_and_its_error():
    from eval.suites import SUITES, get_suite

    assert set(SUITES.names()) == {"metaworld", "dmcontrol", "kitchen", "metaworld-corpus", "dmcontrol-corpus", "kitchen-corpus"}
    assert get_suite("metaworld").name == "metaworld"
    with pytest.raises(RegistryError, match="unknown suite 'robosuite'; known: .*metaworld"):
        get_suite("robosuite")


def test_post_pretrain_suites_come_from_the_configs():
    from stp.pretrain import post_pretrain_suites

    assert post_pretrain_suites() == ["dmcontrol", "kitchen", "metaworld"]


def test_missing_default_corpus_names_the_command(tmp_path, monkeypatch):
    """Without a registered builder, the data layer's error says how to build the corpus."""
    from stp.data import corpus

    monkeypatch.setattr(corpus, "CORPUS_BUILDERS", Registry("corpus builder"))  # no `stp.corpus` entry point
    with pytest.raises(DataError, match="stp demos --corpus"):
        corpus.default_sources(tmp_path / "corpus")
    assert corpus.CORPUS_NAME in Registry("corpus builder", group="stp.corpus").names()  # eval registers one


def test_cache_root_is_one_setting(monkeypatch, tmp_path):
    from eval.features import default_cache_dir
    from stp.data.corpus import default_corpus_root
    from stp.data.sources import default_cache_dir as index_dir
    from stp.io import cache_root

    monkeypatch.setenv("STP_CACHE", str(tmp_path / "c"))
    assert (default_cache_dir(), index_dir(), default_corpus_root().parent.parent) == (
        tmp_path / "c" / "embeddings", tmp_path / "c" / "index", tmp_path / "c")
    monkeypatch.delenv("STP_CACHE")
    monkeypatch.setenv("STP_CACHE_DIR", str(tmp_path / "old"))
    with pytest.warns(DeprecationWarning, match="STP_CACHE_DIR"):
        assert cache_root() == tmp_path / "old"
