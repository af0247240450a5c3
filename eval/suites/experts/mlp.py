"""The distilled DMControl expert: a state MLP (eval/experts/distill.py trains it from the planner) and its
weights per task in distilled/{task}/ (safetensors + summary.json); DMControlSuite.make_expert(expert="mlp")."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from eval.suites.base import StateFeedbackExpert
from stp.errors import DataError
from stp.io import atomic_write, write_text_atomic

DISTILLED_DIR = Path(__file__).parent / "distilled"


class StateMLP(torch.nn.Module):
    """dm_control observation -> action in [-1, 1]: (x - mean) / std -> [Linear, ReLU] x 2 -> Linear -> tanh."""

    def __init__(self, state_dim: int, action_dim: int, hidden: int = 256):
        super().__init__()
        self.register_buffer("mean", torch.zeros(state_dim))
        self.register_buffer("std", torch.ones(state_dim))
        self.net = torch.nn.Sequential(torch.nn.Linear(state_dim, hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, hidden),
                                       torch.nn.ReLU(), torch.nn.Linear(hidden, action_dim))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net((state - self.mean) / self.std))


class MLPExpert(StateFeedbackExpert):
    """The distilled expert: a deterministic function of the observation's state (no hidden plan, no noise)."""

    def __init__(self, model: StateMLP, action_noise: float = 0.0):
        self.model = model.eval()
        super().__init__(self._action, action_noise)

    @torch.inference_mode()
    def _action(self, state: np.ndarray) -> np.ndarray:
        state = np.asarray(state, np.float32)
        if state.shape != self.model.mean.shape:  # e.g. weights distilled before the reacher's state became cos/sin
            raise DataError(f"distilled expert takes a {self.model.mean.shape[0]}-D state, the env gives {state.shape[0]}-D; "
                            "distil it again (`python -m eval.experts.distill --task TASK`)")
        return self.model(torch.from_numpy(state)[None])[0].numpy()


def save_mlp(model: StateMLP, folder: Path, summary: dict[str, Any]) -> None:
    from safetensors.torch import save_file

    folder.mkdir(parents=True, exist_ok=True)
    meta = {"state_dim": model.mean.shape[0], "action_dim": model.net[-1].out_features, "hidden": model.net[0].out_features}
    tensors = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    with atomic_write(folder / "mlp.safetensors") as tmp:
        save_file(tensors, str(tmp), metadata={"stp_distilled": json.dumps(meta)})
    write_text_atomic(folder / "summary.json", json.dumps({**summary, "architecture": meta}, indent=1))


def load_mlp(folder: str | Path) -> StateMLP:
    from safetensors import safe_open
    from safetensors.torch import load_file

    path = Path(folder) / "mlp.safetensors"
    if not path.is_file():
        raise DataError(f"{path}: no distilled expert (make one with `python -m eval.experts.distill --task TASK`)")
    with safe_open(str(path), "pt") as handle:
        meta = json.loads(handle.metadata()["stp_distilled"])
    model = StateMLP(meta["state_dim"], meta["action_dim"], meta["hidden"])
    model.load_state_dict(load_file(str(path)))
    return model.eval()


def distilled_folder(task: str) -> Path:
    return DISTILLED_DIR / task
