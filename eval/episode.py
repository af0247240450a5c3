"""The one expert-episode loop: demonstrations, `stp experts` and goal images all roll experts out here."""

from __future__ import annotations

import numpy as np


def rollout_expert(
    env, expert, seed: int, horizon: int, stop_after_success: int | None = None, record: bool = True, keep_last: bool = False,
    noise_free_labels: bool = False,
):
    """Roll the expert out from `env.reset(seed)` for up to `horizon` steps.

    Returns (frames, info): frames is a dict of stacked arrays (None when `record` is False),
    info has success (at the last step, the reference metric), ever_success, first_success,
    length and return. `stop_after_success=k` ends the episode k steps after the first success.
    `keep_last=True` adds info["last_observation"], the Observation after the last step (frames hold
    the observations before each action), e.g. a goal image: `stop_after_success=0, keep_last=True`.
    `noise_free_labels=True` records the expert's `label` (its action before action noise) as the action, while
    the noisy one is executed (DART).
    """
    obs = env.reset(seed)
    expert.reset(seed)
    keys = ("images", "proprio", "state", "action", "reward", "success")
    buffers: dict[str, list] = {key: [] for key in keys}
    total, first_success, steps = 0.0, None, 0
    for t in range(horizon):
        action = np.asarray(expert.act(obs), dtype=np.float32)
        if record:
            buffers["images"].append(obs.images)
            buffers["proprio"].append(obs.proprio)
            buffers["state"].append(obs.state)
            label = action
            if noise_free_labels:
                if expert.label is None:
                    raise ValueError(f"{type(expert).__name__} sets no `label` (its action before the noise), which "
                                     "noise_free_labels records")
                label = expert.label
            buffers["action"].append(np.asarray(label, dtype=np.float32))
        obs, reward, done, _ = env.step(action)
        steps = t + 1
        total += float(reward)
        if record:
            buffers["reward"].append(np.float32(reward))
            buffers["success"].append(bool(obs.success))
        if obs.success and first_success is None:
            first_success = t
        if done or (stop_after_success is not None and first_success is not None and t >= first_success + stop_after_success):
            break
    info = {
        "success": bool(obs.success),
        "ever_success": first_success is not None,
        "first_success": first_success,
        "length": steps,
        "return": total,
    }
    if keep_last:
        info["last_observation"] = obs
    if not record:
        return None, info
    frames = {f"image.{camera}": np.stack([images[camera] for images in buffers["images"]]) for camera in env.cameras}
    frames["proprio"] = np.stack(buffers["proprio"]).astype(np.float32)
    frames["state"] = np.stack(buffers["state"]).astype(np.float32)
    frames["action"] = np.stack(buffers["action"]).astype(np.float32)
    frames["reward"] = np.asarray(buffers["reward"], dtype=np.float32)
    frames["success"] = np.asarray(buffers["success"], dtype=bool)
    return frames, info

