"""Export a trained team's actors for decentralized execution on the UAVs (ONNX).

The exported graph is the greedy policy: observations (B, n, obs_dim) in, actions (B, n, 3)
in [-1, 1] out, batch size free.  MADDPG's is ``tanh(mu(o))``, MASAC's ``tanh(mean(o))``.
Each UAV can run the whole team's graph and read its own row, or the graph can be split per
agent; the weights are the same ones the learner trained.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn

from agents.learner import TeamLearner
from agents.masac import MASAC


class GreedyActor(nn.Module):
    """The team's deterministic policy as a standalone module (batch-major in and out)."""

    def __init__(self, learner: TeamLearner) -> None:
        super().__init__()
        self.actor = learner.actor
        self.gaussian = isinstance(learner, MASAC)
        self.action_dim = learner.spec.action_dim

    def forward(self, obs: Tensor) -> Tensor:
        out = self.actor(obs.transpose(0, 1))
        if self.gaussian:
            out = out[..., : self.action_dim]  # the mean; the log-std is not needed
        return torch.tanh(out).transpose(0, 1)


def export_onnx(learner: TeamLearner, path: str | Path) -> Path:
    """Write the team's greedy actors as an ONNX graph with inputs ``obs`` -> ``actions``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module = GreedyActor(learner).cpu().eval()
    example = torch.zeros(2, learner.spec.n_agents, learner.spec.obs_dim)
    batch = torch.export.Dim("batch", min=1)
    torch.onnx.export(
        module,
        (example,),
        str(path),
        input_names=["obs"],
        output_names=["actions"],
        dynamo=True,
        dynamic_shapes={"obs": {0: batch}},
        verbose=False,
    )
    learner.actor.to(learner.device)
    return path
