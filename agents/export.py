"""Export a trained team's actors for decentralized execution on the UAVs (ONNX).

The exported graph is the greedy policy: observations (B, n, obs_dim) in, actions (B, n, 3)
in [-1, 1] out, batch size free.  MADDPG's is ``tanh(mu(o))``, MASAC's ``tanh(mean(o))``,
MAPPO's and IPPO's the normalised observation through the shared actor, the Gaussian means
clipped and the jammer switched on where its probability exceeds one half.  Each UAV can
run the whole team's graph and read its own row, or the graph can be split per agent; the
weights (and an on-policy learner's observation statistics) are the ones the learner trained.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn

from agents.learner import TeamLearner


class GreedyActor(nn.Module):
    """The team's deterministic policy as a standalone module (batch-major in and out)."""

    def __init__(self, learner: TeamLearner) -> None:
        super().__init__()
        self.policy = learner.greedy_module()

    def forward(self, obs: Tensor) -> Tensor:
        return self.policy(obs.transpose(0, 1)).transpose(0, 1)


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
    for m in learner.modules().values():
        m.to(learner.device)
    return path
