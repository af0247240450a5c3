"""Sim videos of a task for the action-conditioned MaskViT and the planner: random motion mixed with
noisy approaches to the goal.

A video is `frames` control steps of one seeded episode: frame t is the observation before action
t. With `warmup_steps`, a video starts after a random number of unrecorded control steps, so that
clips also start from the arm poses a planning episode reaches, not only from the reset pose.
A share `approach_fraction` of the videos (drawn per video) are noisy approaches: each action is
the proportional controller `approach_action` towards the goal plus N(0, approach_noise^2) noise,
in warm-up and recorded steps alike; the other videos are random motion (actions uniform in the
box, each held for `hold` steps so the arm moves visibly). Random videos alone never show the arm
near the goal, where planning needs the model most (issue 17). Every action is applied
`action_repeat` times per control step (MetaWorld moves the hand <= 1 cm per physics step, under a
pixel at 64 px); only the last physics step is rendered. Saved as one .npz (frames uint8
(N, T, H, W, 3), actions float32 (N, T, A), seeds int64 (N,), approach bool (N,), goal_distance
float32 (N, T)), written atomically.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from stp.progress import bar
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
    warmup_steps: int = 0  # each video starts after U{0..warmup_steps} unrecorded control steps
    approach_fraction: float = 0.0  # share of videos that are noisy approaches to the goal (the rest: random motion)
    approach_noise: float = 0.3  # std of the Gaussian noise on an approach's actions (actions are in [-1, 1])

    def validate(self) -> None:
        if not 0 <= self.approach_fraction <= 1:
            raise ValueError(f"videos.approach_fraction must be in [0, 1], got {self.approach_fraction}")
        if self.approach_fraction > 0 and self.suite != "metaworld":
            raise ValueError(f"videos.approach_fraction > 0 needs a goal position: only suite 'metaworld' has one here, got {self.suite!r}")


def step_env(env, action: np.ndarray, repeat: int):
    """Apply `action` `repeat` times; returns the last (observation, success).

    Only the last physics step renders (a render costs ~80x a MetaWorld physics step): the env's
    camera views are switched off for the others, when it has them (`_views`, MetaWorldEnv).
    """
    success = False
    views = getattr(env, "_views", None)
    for i in range(repeat):
        if views is not None:
            env._views = views if i == repeat - 1 else {}
        try:
            obs, _, _, info = env.step(action)
        finally:
            if views is not None:
                env._views = views
        success = success or bool(obs.success)
    return obs, success


# MetaWorld reach: its success test is the gripper's tool centre within 5 cm of the target.
def goal_distance(env) -> float:
    """Distance the MetaWorld success test uses: tool centre to target (success <= 5 cm).

    Not the observation's hand position, which is the end-effector body about 4.5 cm above the tool centre.
    """
    return float(np.linalg.norm(env.env.tcp_center - env.env._target_pos))


def approach_action(env, gain: float = 10.0) -> np.ndarray:
    """Proportional control of the tool centre (not the hand body the scripted reach expert steers) to the target."""
    delta = env.env._target_pos - env.env.tcp_center
    return np.clip(np.r_[gain * delta, 0.0], env.action_low, env.action_high).astype(np.float32)


def make_env(cfg: VideoConfig):
    from eval.suites import get_suite

    cameras = None if cfg.camera is None else (cfg.camera,)
    return get_suite(cfg.suite).make_env(cfg.task, cameras=cameras, image_size=cfg.image_size)


def frame_of(obs) -> np.ndarray:
    return next(iter(obs.images.values()))


def collect_random_videos(cfg: VideoConfig, path: str | Path | None = None, first_seed: int | None = None) -> dict[str, np.ndarray]:
    """Roll out `cfg.episodes` episodes (random motion or noisy approaches); save to `path` (.npz) if given."""
    cfg.validate()
    seed0 = cfg.seed if first_seed is None else first_seed
    frames, actions, seeds, approach, distances = [], [], [], [], []
    env = make_env(cfg)
    try:
        for ep in bar(range(cfg.episodes), desc=f"{cfg.suite}/{cfg.task} videos", leave=False):
            seed = seed0 + ep
            rng = np.random.default_rng(seed)
            obs = env.reset(seed)
            approaching = cfg.approach_fraction > 0 and bool(rng.random() < cfg.approach_fraction)
            action = None

            def next_action(t: int) -> np.ndarray:
                if approaching:
                    noisy = approach_action(env) + rng.normal(0.0, cfg.approach_noise, size=env.action_dim)
                    return np.clip(noisy, env.action_low, env.action_high).astype(np.float32)
                if t % cfg.hold == 0:
                    return rng.uniform(env.action_low, env.action_high).astype(np.float32)
                return action

            if cfg.warmup_steps > 0:
                for t in range(int(rng.integers(0, cfg.warmup_steps + 1))):
                    action = next_action(t)
                    obs, _ = step_env(env, action, cfg.action_repeat)
            if not approaching:  # an unused draw: random videos stay those of earlier versions, seed for seed
                rng.uniform(env.action_low, env.action_high)
            video, acts, dist = [], [], []
            for t in range(cfg.frames):
                action = next_action(t)
                video.append(frame_of(obs))
                acts.append(action)
                dist.append(goal_distance(env) if cfg.suite == "metaworld" else np.nan)
                if t + 1 < cfg.frames:
                    obs, _ = step_env(env, action, cfg.action_repeat)
            frames.append(np.stack(video))
            actions.append(np.stack(acts))
            seeds.append(seed)
            approach.append(approaching)
            distances.append(dist)
    finally:
        env.close()
    data = {"frames": np.stack(frames), "actions": np.stack(actions).astype(np.float32), "seeds": np.array(seeds, dtype=np.int64),
            "approach": np.array(approach, dtype=bool), "goal_distance": np.array(distances, dtype=np.float32)}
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
