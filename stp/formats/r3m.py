"""`r3m`: R3M's checkpoint (facebookresearch/r3m `model.pt`): a torch file {"r3m": the DataParallel
state dict of R3M, keys "module.convnet.<torchvision ResNet>" plus the language heads
"module.lang_enc.*" / "module.lang_rew.*", ...}.

The encoder is R3M's: a torchvision ResNet-18 / 34 / 50 (told apart by the tensors) with
`fc = Identity`, its global-average-pooled features (512 / 2048-d, pool `head`), the language heads
dropped (R3M's `remove_language_head`). Preprocessing is R3M's forward: pixels / 255, ImageNet
mean/std, 224 px; frames of another size are resized to 256 and centre-cropped to 224
(R3M's Resize(256) + CenterCrop(224)).
"""

from __future__ import annotations

from pathlib import Path

import torch

from stp.encoder import IMAGENET_MEAN, IMAGENET_STD, Encoder
from stp.errors import CheckpointError
from stp.formats import EncoderFormat, register_format
from stp.formats._foreign import check_pool

PREFIX = "module.convnet."
LAYOUT = '{"r3m": state dict with "module.convnet." ResNet keys}'


def _read(path: Path) -> dict[str, torch.Tensor]:
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:
        raise CheckpointError(f"{path}: cannot read as an R3M checkpoint {LAYOUT}: {error}") from None
    state = obj.get("r3m") if isinstance(obj, dict) else None
    found = f"top-level keys {sorted(obj)[:5]}" if isinstance(obj, dict) else type(obj).__name__
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: expected the R3M layout {LAYOUT}, found {found}")
    convnet = {k.removeprefix(PREFIX): v for k, v in state.items() if k.startswith(PREFIX)}
    if not convnet:
        raise CheckpointError(f"{path}: expected the R3M layout {LAYOUT}, found 'r3m' keys {list(state)[:5]}")
    return convnet


def resnet_of(state: dict[str, torch.Tensor], source: str) -> str:
    """torchvision ResNet name from the block counts per stage (R3M released 18, 34 and 50)."""
    blocks = tuple(1 + max((int(k.split(".")[1]) for k in state if k.startswith(f"layer{i}.")), default=-1) for i in range(1, 5))
    bottleneck = "layer1.0.conv3.weight" in state
    names = {((2, 2, 2, 2), False): "resnet18", ((3, 4, 6, 3), False): "resnet34", ((3, 4, 6, 3), True): "resnet50"}
    if (blocks, bottleneck) not in names:
        raise CheckpointError(f"{source}: R3M convnet with stage depths {blocks} ({'bottleneck' if bottleneck else 'basic'} "
                              "blocks) is not ResNet-18 / 34 / 50")
    return names[(blocks, bottleneck)]


def load(path, pool: str | None = None, **_ignored) -> Encoder:
    import torchvision

    path = Path(path).expanduser()
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    check_pool(pool or "head", ("head",), str(path), "R3M (global average pool)")
    state = _read(path)
    arch = resnet_of(state, str(path))
    convnet = getattr(torchvision.models, arch)(weights=None)
    convnet.fc = torch.nn.Identity()
    missing, unexpected = convnet.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise CheckpointError(f"{path}: R3M convnet tensors do not match torchvision {arch}: missing {missing[:4]}, unexpected {unexpected[:4]}")
    convnet.embed_dim = 2048 if arch == "resnet50" else 512
    return Encoder(convnet, 224, IMAGENET_MEAN, IMAGENET_STD, name=f"r3m-{arch}", source=str(path.resolve()),
                   crop_pct=224 / 256, settings={"format": "r3m", "model": arch, "pool": "head"})


def detect(path: Path) -> bool:
    from stp.checkpoint import checkpoint_layout

    layout = checkpoint_layout(path) if path.suffix != ".safetensors" else None
    return layout is not None and layout[0] is None and "r3m" in layout[1]


FORMAT = register_format(EncoderFormat("r3m", detect, load, "R3M's model.pt ({'r3m': 'module.convnet.' ResNet-18/34/50})"))
