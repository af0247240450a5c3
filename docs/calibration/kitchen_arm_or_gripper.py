"""Why does the kitchen's state-BC fail? Replays `stp bc`'s saved state-control policies of one task.

For each policy (runs/calibration/bc/LABEL/TASK/state/policies/TASK/seed*.safetensors) and its BC seed's
episode seeds, two rollouts per episode seed (`eval.episode.rollout_expert`, success at the last step as in `stp bc`):
- `policy`: the policy alone, logging for the failed episodes the closest approach of the end effector to the
  expert's grasp point and whether the fingers closed (it does not reproduce every episode of the record: a
  marginal episode can flip between the rollout pool and this plain loop; the cause is not traced);
- `expert arm + policy gripper`: the scripted expert's 7 arm actions, the policy's 2 finger actions.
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
from eval.episode import rollout_expert
from eval.rollout import episode_seeds
from eval.suites import get_suite
from eval.suites.base import Expert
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


class PolicyAgent(Expert):
    """The policy's actions (its arm's replaced by the shadowing expert's with `mix`); it tracks the hand's closest
    approach to the grasp point and whether the fingers closed, for `eval.episode.rollout_expert` to drive."""

    def __init__(self, env, expert, policy: torch.nn.Module, mix: bool):
        self.env, self.expert, self.policy, self.mix = env, expert, policy, mix
        # the policy's state dims (input = state + 9 proprio): 62 for policies trained before the state had its sites
        self.dims = policy.input_dim - 9

    def reset(self, seed: int) -> None:
        self.expert.reset(seed)
        self.closest, self.closed = np.inf, False

    def act(self, observation) -> np.ndarray:
        inputs = np.concatenate([observation.state[: self.dims], observation.proprio])[None].astype(np.float32)
        with torch.no_grad():
            action = self.policy(torch.from_numpy(inputs))[0].numpy()
        expert_action = self.expert.act(observation)  # every step: its phase machine follows the episode
        if self.mix:
            action[:7] = expert_action[:7]
        grasp = GRASP_POINT[self.env.task](self.env)
        self.closest = min(self.closest, float(np.linalg.norm(self.expert.ee_pos - grasp)))
        self.closed |= bool(self.env.data.qpos[7:9].mean() < OPEN_FINGERS - 0.005)
        return np.clip(action, -1.0, 1.0)


def rollout(env, agent: PolicyAgent, seed: int) -> dict:
    _, info = rollout_expert(env, agent, seed, env.horizon, record=False)
    return {"success": info["success"], "closest_cm": round(100 * agent.closest, 1), "fingers_closed": agent.closed}


def main(run: str, task: str, episodes: int) -> None:
    suite = get_suite("kitchen")
    env = suite.make_env(task, cameras=())
    expert = suite.make_expert(env)
    torch.set_num_threads(1)
    for path in sorted((Path(run) / "policies" / task).glob("seed*.safetensors")):
        seed = int(path.name[4:].split("-")[0])
        policy = load(path)
        alone = [rollout(env, PolicyAgent(env, expert, policy, False), s) for s in episode_seeds(seed, episodes)]
        mixed = [rollout(env, PolicyAgent(env, expert, policy, True), s) for s in episode_seeds(seed, episodes)]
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
