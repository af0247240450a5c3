"""Video-prediction metrics: PSNR / SSIM, LPIPS and FVD, from weight files the user supplies.

Nothing is downloaded. LPIPS (Zhang et al., 2018) is the `lpips` package: its linear layers
(`weights/v0.1/{net}.pth`) ship inside the package, its backbone comes from the user's torchvision
state dict (e.g. `alexnet-owt-7be5be79.pth`). FVD (Unterthiner et al., 2018) uses the Kinetics-400
I3D TorchScript port of StyleGAN-V (`i3d_torchscript.pt`), called as
`detector(x, rescale=False, resize=True, return_features=True)` on float (N, 3, T, H, W) in [-1, 1]
(it resizes to 224 x 224 itself) -> (N, 400) features before the softmax.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import numpy as np
import torch

from maskvit.frames import to_model_range

log = logging.getLogger("maskvit")

# LPIPS backbone -> (torchvision architecture, its ImageNet weight file, smallest frame side its layers accept)
LPIPS_NETS = {
    "alex": ("alexnet", "alexnet-owt-7be5be79.pth", 31),
    "vgg": ("vgg16", "vgg16-397923af.pth", 16),
    "squeeze": ("squeezenet1_1", "squeezenet1_1-b8a52dc0.pth", 17),
}
MIN_I3D_FRAMES = 10  # I3D's temporal strides and final 2-frame pool need >= 9-10 frames (common_metrics_on_video_quality: 10)
MIN_FVD_VIDEOS = 256  # the usual FVD sample size (MaskViT: batches of 256); fewer videos give a noisy, biased value


def psnr_ssim(pred: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Mean PSNR / SSIM (scikit-image, data_range 255) over uint8 (N, H, W, 3) frames."""
    from skimage.metrics import peak_signal_noise_ratio, structural_similarity

    p = [peak_signal_noise_ratio(t, q, data_range=255) for q, t in zip(pred, truth)]
    s = [structural_similarity(t, q, data_range=255, channel_axis=-1) for q, t in zip(pred, truth)]
    return float(np.mean(p)), float(np.mean(s))


# --------------------------------------------------------------------------------------------
# LPIPS
# --------------------------------------------------------------------------------------------
def _read_state_dict(path: Path, what: str) -> dict[str, torch.Tensor]:
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path}: file not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # a pickle of a whole model, a TorchScript archive, not a torch file at all
        raise ValueError(f"{what} {path}: not a readable torch state dict ({type(e).__name__}: {e})") from e
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"{what} {path}: expected a state dict (name -> tensor), got {type(state).__name__}")
    return state


def load_lpips(weights: str | Path, net: str = "alex", device: str | torch.device = "cpu"):
    """LPIPS v0.1 network: the package's bundled linear layers + the backbone from `weights`.

    `weights` is torchvision's ImageNet state dict of the backbone (LPIPS_NETS: e.g.
    alexnet-owt-7be5be79.pth for alex); its `features.*` tensors are
    loaded into LPIPS's feature slices. The network is built with a random backbone
    (`pnet_rand=True`), so torchvision never tries to download one.
    """
    import lpips

    if net not in LPIPS_NETS:
        raise ValueError(f"LPIPS net must be one of {sorted(LPIPS_NETS)}, got {net!r}")
    arch, file_name, _ = LPIPS_NETS[net]
    path = Path(weights)
    state = _read_state_dict(path, f"LPIPS backbone weights (torchvision {arch}, e.g. {file_name})")
    with warnings.catch_warnings():  # lpips calls torchvision's deprecated `pretrained=False`, still accepted by 0.26
        warnings.filterwarnings("ignore", category=UserWarning, module=r"torchvision\.models\._utils")
        model = lpips.LPIPS(net=net, version="0.1", pretrained=True, pnet_rand=True, verbose=False)
    # LPIPS slices keep torchvision's indices: net.slice{k}.{i}.weight <- features.{i}.weight
    targets = {name: "features." + name.split(".", 1)[1] for name in model.net.state_dict()}
    missing = [src for src in targets.values() if src not in state]
    if missing:
        raise ValueError(f"LPIPS backbone weights {path}: not a torchvision {arch} state dict for net={net!r}; "
                         f"missing {len(missing)} of {len(targets)} feature tensors, e.g. {missing[:3]}")
    own = model.net.state_dict()
    wrong = [f"{src} {tuple(state[src].shape)} != {tuple(own[dst].shape)}" for dst, src in targets.items()
             if state[src].shape != own[dst].shape]
    if wrong:
        raise ValueError(f"LPIPS backbone weights {path}: shapes do not match torchvision {arch}: {wrong[:3]}")
    model.net.load_state_dict({dst: state[src] for dst, src in targets.items()})
    return model.to(device).eval()


@torch.no_grad()
def lpips_distance(pred_u8: np.ndarray, truth_u8: np.ndarray, model, batch_size: int = 64) -> float:
    """Mean LPIPS over uint8 (N, H, W, 3) frame pairs (images in [-1, 1], the package's convention)."""
    if pred_u8.shape != truth_u8.shape:
        raise ValueError(f"LPIPS: prediction {pred_u8.shape} and truth {truth_u8.shape} differ in shape")
    min_side = LPIPS_NETS[model.pnet_type][2]
    if min(pred_u8.shape[1:3]) < min_side:
        raise ValueError(f"LPIPS net {model.pnet_type!r} needs frames of at least {min_side} px per side, got {pred_u8.shape[1:3]}")
    device = model.scaling_layer.shift.device
    values = []
    for i in range(0, len(pred_u8), batch_size):
        p, t = (to_model_range(torch.from_numpy(a[i : i + batch_size])).to(device) for a in (pred_u8, truth_u8))
        values.append(model(p, t).flatten().cpu())
    return float(torch.cat(values).double().mean())


# --------------------------------------------------------------------------------------------
# FVD
# --------------------------------------------------------------------------------------------
def load_i3d(path: str | Path, device: str | torch.device = "cpu") -> torch.jit.ScriptModule:
    """The I3D TorchScript detector (`i3d_torchscript.pt`), in eval mode."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"I3D weights {path}: file not found (expected the TorchScript file i3d_torchscript.pt)")
    try:
        return torch.jit.load(str(path), map_location=device).eval()
    except Exception as e:  # e.g. a torch.save'd state dict or a TF checkpoint
        raise ValueError(f"I3D weights {path}: not a TorchScript module; FVD needs the TorchScript port "
                         f"i3d_torchscript.pt ({type(e).__name__}: {e})") from e


def i3d_frames(frames: int) -> int:
    """Clip length I3D sees: clips shorter than MIN_I3D_FRAMES are padded to it."""
    return max(frames, MIN_I3D_FRAMES)


@torch.no_grad()
def i3d_features(videos_u8: np.ndarray, detector, batch_size: int = 8, device: str | torch.device = "cpu") -> np.ndarray:
    """uint8 (N, T, H, W, 3) videos -> float64 (N, D) I3D features.

    Clips shorter than MIN_I3D_FRAMES are padded by repeating the first frame (T_pad // 2 times) in
    front and the last frame at the end (the rest), the symmetric first/last-frame padding of DFoT.
    """
    if videos_u8.ndim != 5 or videos_u8.shape[-1] != 3 or videos_u8.dtype != np.uint8:
        raise ValueError(f"I3D features need uint8 videos (N, T, H, W, 3), got {videos_u8.dtype} {videos_u8.shape}")
    pad = i3d_frames(videos_u8.shape[1]) - videos_u8.shape[1]
    features = []
    for i in range(0, len(videos_u8), batch_size):
        x = to_model_range(torch.from_numpy(videos_u8[i : i + batch_size]))  # (B, T, 3, H, W) in [-1, 1]
        if pad:
            x = torch.cat([x[:, :1].expand(-1, pad // 2, -1, -1, -1), x, x[:, -1:].expand(-1, pad - pad // 2, -1, -1, -1)], dim=1)
        out = detector(x.transpose(1, 2).contiguous().to(device), rescale=False, resize=True, return_features=True)
        if out.ndim != 2 or len(out) != len(x):
            raise ValueError(f"I3D detector returned {tuple(out.shape)} for {len(x)} videos; expected (videos, features)")
        features.append(out.double().cpu().numpy())
    return np.concatenate(features)


def feature_stats(features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and (unbiased) covariance of (N, D) features."""
    return features.mean(axis=0), np.atleast_2d(np.cov(features, rowvar=False))


def frechet_distance(mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray) -> float:
    """||mu1 - mu2||^2 + Tr(S1 + S2 - 2 sqrt(S1 S2)), the Fréchet distance of two Gaussians (real part)."""
    from scipy.linalg import sqrtm

    covmean = sqrtm(sigma1 @ sigma2)
    return float(np.real(np.square(mu1 - mu2).sum() + np.trace(sigma1 + sigma2 - 2 * covmean)))


def fvd(pred_features: np.ndarray, truth_features: np.ndarray) -> dict:
    """FVD of predicted vs real videos from their I3D features: {value, num_videos[, warning]}.

    Warns below MIN_FVD_VIDEOS: the covariance of 400-d features from a few videos is rank-deficient
    and the value is then dominated by sampling noise (not comparable to published numbers).
    """
    n = len(pred_features)
    if n < 2 or len(truth_features) != n:
        raise ValueError(f"FVD needs the same number (>= 2) of predicted and real videos, got {n} and {len(truth_features)}")
    record = {"value": frechet_distance(*feature_stats(pred_features), *feature_stats(truth_features)), "num_videos": n}
    if n < MIN_FVD_VIDEOS:
        record["warning"] = f"FVD from {n} videos (under {MIN_FVD_VIDEOS}): very noisy, not comparable to published values"
        log.warning(record["warning"])
    return record


# --------------------------------------------------------------------------------------------
# All metrics of a prediction run (what `stp maskvit predict` writes to metrics.json)
# --------------------------------------------------------------------------------------------
def prediction_metrics(truth_u8: np.ndarray, predictions: dict[str, np.ndarray], future: np.ndarray, lpips_model=None,
                       i3d=None, lpips_net: str = "alex", lpips_weights: str | None = None, i3d_weights: str | None = None,
                       device: str | torch.device = "cpu") -> dict:
    """Metrics of each row of `predictions` (name -> uint8 (N, F, H, W, 3) frames at the clip's `future` indices)
    against the true clips `truth_u8` (N, T, H, W, 3): PSNR / SSIM over all predicted frames, LPIPS with
    `lpips_model`, FVD with `i3d` over whole clips (true context frames + the row's frames, the BAIR
    protocol), per-step PSNR of the "maskvit" and "copy_last_frame" rows; LPIPS / FVD are "not
    computed" without their weight files (never a proxy under their names)."""
    flat = lambda a: a.reshape(-1, *a.shape[-3:])  # noqa: E731
    truth_f = flat(truth_u8[:, future])
    results: dict = {}
    fvd_record: dict = {}
    if i3d is not None:
        truth_features = i3d_features(truth_u8, i3d, device=device)
    for name, frames in predictions.items():
        p, s = psnr_ssim(flat(frames), truth_f)
        results[name] = {"psnr": p, "ssim": s}
        if lpips_model is not None:
            results[name]["lpips"] = lpips_distance(flat(frames), truth_f, lpips_model)
        if i3d is not None:
            clip = truth_u8.copy()
            clip[:, future] = frames
            fvd_record = fvd(i3d_features(clip, i3d, device=device), truth_features)
            results[name]["fvd"] = fvd_record.pop("value")  # the rest (num_videos, warning) is the same for every row
    results["per_step_psnr"] = {
        name: [psnr_ssim(predictions[name][:, k], truth_u8[:, t])[0] for k, t in enumerate(future)]
        for name in ("maskvit", "copy_last_frame") if name in predictions
    }
    arch, file_name, _ = LPIPS_NETS[lpips_net]
    results["lpips"] = ({"net": lpips_net, "version": "0.1", "weights": lpips_weights, "over": "predicted frames, mean"}
                        if lpips_model is not None else
                        f"not computed: set metrics.lpips_weights=<torchvision {arch} state dict, e.g. {file_name}> (net: metrics.lpips_net)")
    T = int(truth_u8.shape[1])
    results["fvd"] = ({"weights": i3d_weights, "frames": T, "i3d_frames": i3d_frames(T), "over": "whole clips: true context + predicted frames",
                       **fvd_record}
                      if i3d is not None else "not computed: set metrics.i3d_weights=<the I3D TorchScript file i3d_torchscript.pt>")
    return results
