"""STP toolkit: a shared ViT encoder pre-trained by MAE, STP or MaskViT, for robot control."""

from stp.env import setup_environment


def load_encoder(spec, **options):
    """Any supported checkpoint (a path, `FORMAT:PATH` or `random:ARCH`) as a frozen encoder (stp.formats)."""
    from stp.formats import load_encoder as _load_encoder

    return _load_encoder(spec, **options)


__all__ = ["load_encoder", "setup_environment"]
