"""ONNX export of a team's actors gives the same actions as torch."""

import numpy as np
import pytest
import torch

from agents.batch import TeamSpec
from agents.config import MADDPGConfig, MASACConfig
from agents.export import GreedyActor, export_onnx
from agents.maddpg import MADDPG
from agents.masac import MASAC
from agents.ppo import MAPPO
from agents.ppo_config import MAPPOConfig

pytestmark = pytest.mark.in_process

ort = pytest.importorskip("onnxruntime")
SPEC = TeamSpec("blue", 3, 3, 3, 40, 61)


def trained_mappo() -> MAPPO:
    """A MAPPO team whose observation statistics are not the identity's, so that the export
    must carry them (and a jammer head that decides both ways)."""
    learner = MAPPO(MAPPOConfig(hidden=(32, 32)), SPEC, device="cpu")
    rng = np.random.default_rng(1)
    learner.actor.norm.update(torch.as_tensor(rng.normal(0.3, 2.0, (500, 40))))
    with torch.no_grad():
        for p in learner.actor.body.parameters():
            p.add_(torch.as_tensor(rng.normal(0, 0.3, p.shape), dtype=p.dtype))
    return learner


@pytest.mark.parametrize(
    "learner",
    [
        pytest.param(
            lambda: MADDPG(MADDPGConfig(hidden=(32, 32)), SPEC, device="cpu"), id="maddpg"
        ),
        pytest.param(
            lambda: MASAC(MASACConfig(hidden=(32, 32), share_parameters=True), SPEC, device="cpu"),
            id="masac-shared",
        ),
        pytest.param(lambda: trained_mappo(), id="mappo-normalised"),
    ],
)
def test_onnx_actions_equal_torch_actions(tmp_path, learner):
    lrn = learner()
    path = export_onnx(lrn, tmp_path / "actors.onnx")
    session = ort.InferenceSession(str(path))
    obs = np.random.default_rng(0).uniform(-1, 1, (17, 3, 40)).astype(np.float32)
    got = session.run(["actions"], {"obs": obs})[0]
    want = lrn.act(obs, False, np.random.default_rng(0))
    np.testing.assert_allclose(got, want, atol=1e-5)
    if isinstance(lrn, MAPPO):  # the switch and the clip are in the graph, and decide
        assert set(np.unique(want[..., 2])) == {-1.0, 1.0}
    with torch.no_grad():
        np.testing.assert_allclose(GreedyActor(lrn)(torch.from_numpy(obs)).numpy(), want, atol=1e-6)
