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


def test_every_builtin_module_registers_and_maskvit_registers_itself():
    """Each module of stp/formats/ registers a format, each of stp/models/ its objective; maskvit/registration.py
    adds its format and objective."""
    from maskvit.model import MaskViT
    from stp.formats import _format_modules
    from stp.models.objective import _objective_modules
    from stp.registry import builtin_packages, registration_modules

    import importlib

    from stp.formats import EncoderFormat

    registered = [fmt for _, fmt in ENCODER_FORMATS.items()]
    for module in _format_modules():  # one file per format: it registers what it defines
        defined = [v for v in vars(importlib.import_module(module)).values() if isinstance(v, EncoderFormat)]
        assert defined and all(any(fmt is d for fmt in registered) for d in defined), module
    for module in _objective_modules():  # one file per objective: its OBJECTIVE is the registered one
        objective = getattr(importlib.import_module(module), "OBJECTIVE", None)
        assert objective is None or OBJECTIVES.get(objective.name) is objective, module
    assert {"vit", "mae", "stp", "state"} <= set(OBJECTIVES.names())  # found without an inline list
    assert "maskvit" in ENCODER_FORMATS and set(builtin_packages()) >= {"stp", "eval", "maskvit"}
    assert "maskvit.registration" in registration_modules()
    assert OBJECTIVES.get("maskvit").constructor is MaskViT and not OBJECTIVES.get("maskvit").vit_named
    with pytest.raises(ValueError, match=r"expected \[.*\]vit_"):
        create_model("maskvit_vit_tiny_patch16")  # MaskViT has its own config, not a ViT name


@pytest.mark.parametrize("name", OBJECTIVES.names())
def test_objective_contract(name):
    """Every registered objective: a ViT-named one builds at a ViT size, its checkpoints record its name, and a
    pre-training model returns a finite scalar loss (and scalar metrics) for a batch of the loop's shape."""
    objective = OBJECTIVES.get(name)
    assert objective.name == name and callable(objective.constructor)
    if not objective.vit_named:  # its own config (MaskViT: tests/test_maskvit.py)
        return
    model = create_model(f"{name}_vit_tiny_patch16", img_size=32, depth=1)
    assert objective_of(model) == name
    if name == "vit":  # the bare encoder: images -> [CLS]
        assert model(torch.rand(2, 3, 32, 32)).shape == (2, model.embed_dim)
        return
    # A batch as the data pipeline gives it (frames; with data.with_states / with_actions also states, actions).
    batch = {"frames": torch.rand(2, 2, 3, 32, 32), "mask_noise": torch.rand(2, 2, model.num_patches),
             "states": torch.rand(2, 2, getattr(model, "state_dim", 8)), "actions": torch.rand(2, 2, 4)}
    out = model(batch)
    assert out["loss"].ndim == 0 and torch.isfinite(out["loss"]) and all(v.ndim == 0 for v in out.values())


@pytest.mark.parametrize("name", ENCODER_FORMATS.names())
def test_encoder_format_contract(name, tmp_path):
    """Every registered format: named as registered, and `detect` declines (without raising) what is not its own."""
    fmt = ENCODER_FORMATS.get(name)
    assert fmt.name == name and callable(fmt.detect) and callable(fmt.load)
    text = tmp_path / "notes.txt"
    text.write_text("not a checkpoint")
    empty = tmp_path / "folder"
    empty.mkdir()
    assert not fmt.detect(text) and not fmt.detect(empty)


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

    assert {"metaworld", "dmcontrol", "kitchen"} <= set(SUITES.names())
    assert get_suite("metaworld").name == "metaworld"
    with pytest.raises(RegistryError, match="unknown suite 'robosuite'; known: .*metaworld"):
        get_suite("robosuite")


def _suite_names() -> list[str]:
    from eval.suites import SUITES

    return SUITES.names()


@pytest.mark.parametrize("name", _suite_names())
def test_suite_contract(name):
    """Every registered suite: its evaluation tasks are available, its cpu protocol loads, and its env is seeded
    (the same seed gives the same first frame) and renders each camera at the asked size."""
    import numpy as np

    from eval.suites import get_suite

    suite = get_suite(name)
    assert suite.name == name and set(suite.evaluation_tasks) <= set(suite.available_tasks())
    task = (suite.evaluation_tasks or suite.available_tasks())[0]
    if not name.endswith("-corpus"):
        protocol = suite.protocol("cpu")
        assert protocol.suite == name and set(protocol.tasks) <= set(suite.available_tasks())
    with suite.make_env(task, image_size=32) as env:
        first = env.reset(7)
        images = {camera: image.copy() for camera, image in first.images.items()}
        assert set(images) == set(env.cameras) and all(i.shape == (32, 32, 3) and i.dtype == np.uint8 for i in images.values())
        if name.endswith("-corpus"):  # a corpus task is an expert's motion: its env steps under that expert
            expert = suite.make_expert(env)
            expert.reset(7)
            action = expert.act(first)
        else:
            action = np.zeros(env.action_dim, np.float32)
        observation, reward, done, _ = env.step(action)
        assert np.isfinite(reward) and isinstance(done, (bool, np.bool_)) and set(observation.images) == set(env.cameras)
        again = env.reset(7)
        assert all(np.array_equal(images[c], again.images[c]) for c in env.cameras)


def test_post_pretrain_suites_come_from_the_configs():
    from stp.pretrain import post_pretrain_suites

    assert post_pretrain_suites() == ["dmcontrol", "kitchen", "metaworld"]


def test_missing_default_corpus_names_the_command(tmp_path, monkeypatch):
    """Without a registered builder, the data layer's error says how to build the corpus."""
    from stp.data import corpus

    registered = corpus.CORPUS_BUILDERS
    monkeypatch.setattr(corpus, "CORPUS_BUILDERS", Registry("corpus builder"))  # no builder at all
    with pytest.raises(DataError, match="stp demos --corpus"):
        corpus.default_sources(tmp_path / "corpus")
    assert corpus.CORPUS_NAME in registered.names()  # eval registers one (eval/registration.py)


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
