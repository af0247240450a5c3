"""Random-action videos of a simulated task (what the action-conditioned MaskViT and the planner use).

A video is `frames` control steps of one seeded episode: frame t is the observation before action
t. With `warmup_steps`, a video starts after a random number of unrecorded random control steps,
so that clips also start from the arm poses a planning episode reaches, not only from the reset
pose. Actions are uniform in the action box, each held for `hold` steps (so the arm moves visibly),
and applied `action_repeat` times per control step (MetaWorld moves the hand <= 1 cm per physics
step, under a pixel at 64 px). Saved as one .npz (frames uint8 (N, T, H, W, 3), actions float32
(N, T, A), seeds int64 (N,)), written atomically.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm
from stp.io import atomic_write


@dataclass
class VideoConfig:
    suite: str = "metaworld"
    task: str = "reach"
    episodes: int = 48
    frames: int = 8  # control steps per video
    action_repeat: int = 4  # physics-level env steps per control step
    hold: int = 2  # control steps each random action is held
    image_size: int = 64
    camera: str | None = None  # None: the suite's default camera
    seed: int = 0  # episode i uses reset seed `seed + i`
    warmup_steps: int = 0  # each video starts after U{0..warmup_steps} unrecorded random control steps


def step_env(env, action: np.ndarray, repeat: int):
    """Apply `action` `repeat` times; returns the last (observation, success)."""
    success = False
    for _ in range(repeat):
        obs, _, _, info = env.step(action)
        success = success or bool(obs.success)
    return obs, success


def make_env(cfg: VideoConfig):
    from eval.suites import get_suite

    cameras = None if cfg.camera is None else (cfg.camera,)
    return get_suite(cfg.suite).make_env(cfg.task, cameras=cameras, image_size=cfg.image_size)


def frame_of(obs) -> np.ndarray:
    return next(iter(obs.images.values()))


def collect_random_videos(cfg: VideoConfig, path: str | Path | None = None, first_seed: int | None = None) -> dict[str, np.ndarray]:
    """Roll out `cfg.episodes` random-action episodes; save to `path` (.npz) if given."""
    seed0 = cfg.seed if first_seed is None else first_seed
    frames, actions, seeds = [], [], []
    env = make_env(cfg)
    try:
        for ep in tqdm(range(cfg.episodes), desc=f"{cfg.suite}/{cfg.task} random videos", leave=False):
            seed = seed0 + ep
            rng = np.random.default_rng(seed)
            obs = env.reset(seed)
            if cfg.warmup_steps > 0:
                for t in range(int(rng.integers(0, cfg.warmup_steps + 1))):
                    if t % cfg.hold == 0:
                        warmup_action = rng.uniform(env.action_low, env.action_high).astype(np.float32)
                    obs, _ = step_env(env, warmup_action, cfg.action_repeat)
            video, acts = [], []
            action = rng.uniform(env.action_low, env.action_high).astype(np.float32)
            for t in range(cfg.frames):
                if t % cfg.hold == 0:
                    action = rng.uniform(env.action_low, env.action_high).astype(np.float32)
                video.append(frame_of(obs))
                acts.append(action)
                if t + 1 < cfg.frames:
                    obs, _ = step_env(env, action, cfg.action_repeat)
            frames.append(np.stack(video))
            actions.append(np.stack(acts))
            seeds.append(seed)
    finally:
        env.close()
    data = {"frames": np.stack(frames), "actions": np.stack(actions).astype(np.float32), "seeds": np.array(seeds, dtype=np.int64)}
    if path is not None:
        save_videos(path, data, cfg)
    return data


def save_videos(path: str | Path, data: dict[str, np.ndarray], cfg: VideoConfig) -> None:
    path = Path(path)
    with atomic_write(path) as tmp:
        np.savez_compressed(tmp, config=np.array(json.dumps(asdict(cfg))), **data)


def load_videos(path: str | Path) -> dict[str, np.ndarray]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"video file {path} does not exist (make it with `stp maskvit videos`)")
    with np.load(path) as f:
        missing = {"frames", "actions"} - set(f.files)
        if missing:
            raise ValueError(f"{path}: missing arrays {sorted(missing)} (expected frames (N,T,H,W,3) uint8 and actions (N,T,A))")
        data = {k: f[k] for k in f.files if k != "config"}
    if data["frames"].dtype != np.uint8 or data["frames"].ndim != 5 or data["frames"].shape[-1] != 3:
        raise ValueError(f"{path}: frames must be uint8 (N, T, H, W, 3), got {data['frames'].dtype} {data['frames'].shape}")
    return data


def videos_or_collect(path: str | Path, cfg: VideoConfig, first_seed: int | None = None) -> dict[str, np.ndarray]:
    """Load `path` if it exists (it must have been collected with `cfg`), else collect and save it (resumable step)."""
    if not Path(path).is_file():
        return collect_random_videos(cfg, path, first_seed)
    with np.load(path) as f:
        saved = json.loads(str(f["config"])) if "config" in f.files else None
    if saved is not None:
        saved = {**asdict(VideoConfig()), **saved}  # keys added since the file was written have their defaults
        differ = {k: (saved.get(k), v) for k, v in asdict(cfg).items() if saved.get(k) != v}
        if differ:
            raise ValueError(f"{path} was collected with other settings ({', '.join(f'{k}: {a!r} there, {b!r} now' for k, (a, b) in differ.items())});"
                             " delete it or use another run_dir")
    return load_videos(path)
