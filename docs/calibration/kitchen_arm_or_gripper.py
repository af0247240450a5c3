"""Why does the kitchen's state-BC fail? Replays `stp bc`'s saved state-control policies of one task.

For each policy (runs/calibration/bc/LABEL/TASK/state/policies/TASK/seed*.safetensors) and its BC seed's
episode seeds, three rollouts per episode seed:
- `policy`: the policy alone (it reproduces the record's success: same env, seeds and deterministic policy);
- `expert arm + policy gripper`: the scripted expert's 7 arm actions, the policy's 2 finger actions;
- the policy alone again, logging the closest approach of the end effector to the expert's grasp point and
  whether the fingers closed, for the failed episodes.
Usage: PYTHONPATH=. python docs/calibration/kitchen_arm_or_gripper.py RUN_FOLDER TASK EPISODES > LOG
(microwave and hinge-cabinet: the tasks with a handle grasp). kitchen_arm_or_gripper_microwave.log: the policies of
`KITCHEN_DEMOS=100 KITCHEN_NOISE=0.1 KITCHEN_EPOCHS=240 KITCHEN_EPISODES=20 docs/calibration/run.sh kitchen` (62-D state).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import load_file

from eval.policy import make_policy
from eval.rollout import episode_seeds
from eval.suites import get_suite
from eval.suites.experts.kitchen import HINGE_DROP

GRASP_POINT = {  # the expert's grasp point (eval/suites/experts/kitchen.py)
    "microwave": lambda env: env.data.site("microhandle_site").xpos + np.array([0.0, 0.0, 0.07]),
    "hinge-cabinet": lambda env: env.data.site("hinge_site2").xpos + np.array([0.0, 0.0, -HINGE_DROP]),
}
OPEN_FINGERS = 0.039  # m: the fingers start at 0.04 (open)


def load(path: Path) -> torch.nn.Module:
    with safe_open(str(path), "pt") as f:
        meta = json.loads(f.metadata()["stp_bc"])
    state = load_file(str(path))
    last = max(int(k.split(".")[1]) for k in state if k.startswith("fc_layers."))
    policy = make_policy(meta["policy"], meta["input_dim"], state[f"fc_layers.{last}.bias"].shape[0], small_init=meta["small_init"])
    policy.load_state_dict(state)
    return policy.eval()


def rollout(env, expert, policy, seed: int, mix: bool, horizon: int) -> dict:
    # the policy's state dims (input = state + 9 proprio): 62 for policies trained before the state had its sites
    dims = policy.input_dim - 9
    obs = env.reset(seed)
    expert.reset(seed)
    closest, closed, done = np.inf, False, False
    for _ in range(horizon):
        with torch.no_grad():
            action = policy(torch.from_numpy(np.concatenate([obs.state[:dims], obs.proprio])[None].astype(np.float32)))[0].numpy()
        expert_action = expert.act(obs)
        if mix:
            action[:7] = expert_action[:7]
        closest = min(closest, float(np.linalg.norm(expert.ee_pos - GRASP_POINT[env.task](env))))
        closed |= bool(env.data.qpos[7:9].mean() < OPEN_FINGERS - 0.005)
        obs, _, done, _ = env.step(np.clip(action, -1.0, 1.0))
        if done:
            break
    return {"success": bool(done), "closest_cm": round(100 * closest, 1), "fingers_closed": closed}


def main(run: str, task: str, episodes: int) -> None:
    suite = get_suite("kitchen")
    env = suite.make_env(task, cameras=())
    expert = suite.make_expert(env)
    torch.set_num_threads(1)
    for path in sorted((Path(run) / "policies" / task).glob("seed*.safetensors")):
        seed = int(path.name[4:].split("-")[0])
        policy = load(path)
        alone = [rollout(env, expert, policy, s, False, env.horizon) for s in episode_seeds(seed, episodes)]
        mixed = [rollout(env, expert, policy, s, True, env.horizon) for s in episode_seeds(seed, episodes)]
        failed = [r for r in alone if not r["success"]]
        print(json.dumps({
            "bc_seed": seed, "episodes": episodes,
            "policy": 100 * np.mean([r["success"] for r in alone]),
            "expert arm + policy gripper": 100 * np.mean([r["success"] for r in mixed]),
            "failed: closest approach (cm)": [r["closest_cm"] for r in failed],
            "failed: fingers closed": [r["fingers_closed"] for r in failed],
        }), flush=True)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]))
