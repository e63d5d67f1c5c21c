"""The single-process trainer: runs, records, checkpoints and resumes exactly."""

import json
import re

import numpy as np
import pytest
import torch

from agents import checkpoint, run_folder
from agents.config import MADDPGConfig, MASACConfig
from agents.run_config import FrozenTeam, MADDPGTeam, MASACTeam, RunConfig, ScriptedTeam, preset
from agents.trainer import LocalTrainer
from envs.config import ScenarioConfig
from tests import helpers
from tests.helpers import SMALL_LEARNER, SMALL_SCENARIO

pytestmark = pytest.mark.in_process

# The suite's small run with this module's changes: quicker updates, a short run with
# checkpoints (and the replay in them) every 8 episodes.
TRAINER_LEARNER = dict(update_every=8, warmup_steps=64)
SMALL = {**SMALL_LEARNER, **TRAINER_LEARNER}
SCEN = SMALL_SCENARIO


def small_run(**kw) -> RunConfig:
    base = dict(
        episodes=24, replay={"capacity": 5000}, checkpoint_every=8, checkpoint_replay=True, seed=3
    )
    return helpers.small_run(learner=TRAINER_LEARNER, **{**base, **kw})


def weights(trainer: LocalTrainer, team: str) -> list[torch.Tensor]:
    learner = trainer.teams[team].learner
    return [p.detach().clone() for p in learner.actor.parameters()]


def test_a_run_writes_config_metrics_and_checkpoints(tmp_path):
    run = small_run()
    result = LocalTrainer(run, tmp_path).train()
    assert result.episodes == 24 and result.updates["red"] > 0 and result.updates["blue"] > 0
    assert json.loads((tmp_path / "config.json").read_text()) == run.model_dump(mode="json")
    rows = (tmp_path / "metrics.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 24
    ckpts = sorted(p.name for p in (tmp_path / "checkpoints").iterdir())
    assert ckpts == ["ckpt-00000008.pt", "ckpt-00000016.pt", "ckpt-00000024.pt"]
    for figure in ("reward.png", "win_rate.png"):
        assert (tmp_path / figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    outcomes = [(r.red_outcome, r.blue_outcome) for r in result.history]
    assert all(a == -b for a, b in outcomes)


def test_resume_from_a_checkpoint_continues_exactly(tmp_path):
    run = small_run()
    straight = LocalTrainer(run, tmp_path / "a").train()
    first = LocalTrainer(run, tmp_path / "b")
    first.train(stop_at=8)
    payload = checkpoint.load(tmp_path / "b" / "checkpoints" / "ckpt-00000008.pt")
    resumed = LocalTrainer(run, tmp_path / "c")
    resumed.restore(payload)
    again = resumed.train()
    a = [(r.episode, r.red_return, r.blue_return, r.red_critic_loss) for r in straight.history]
    b = [(r.episode, r.red_return, r.blue_return, r.red_critic_loss) for r in again.history]
    assert a == b


def test_restore_refuses_a_checkpoint_of_another_run(tmp_path):
    LocalTrainer(small_run(), tmp_path).train(stop_at=8)
    payload = checkpoint.load(tmp_path / "checkpoints" / "ckpt-00000008.pt")
    other = LocalTrainer(small_run(seed=4), tmp_path / "x")
    with pytest.raises(ValueError, match="another run configuration.*seed"):
        other.restore(payload)


def test_scripted_and_frozen_teams_never_change(tmp_path):
    LocalTrainer(small_run(episodes=8, checkpoint_every=0), tmp_path / "src").train()
    ckpt = tmp_path / "src" / "checkpoints" / "ckpt-00000008.pt"
    run = small_run(
        red=FrozenTeam(checkpoint=str(ckpt), team="red"),
        blue=ScriptedTeam(name="greedy"),
        episodes=8,
        checkpoint_every=0,
    )
    trainer = LocalTrainer(run, tmp_path / "frozen")
    frozen = trainer.teams["red"].actor
    before = [p.detach().clone() for p in frozen.actor.parameters()]
    result = trainer.train()
    assert result.episodes == 8 and result.updates == {}
    after = list(frozen.actor.parameters())
    assert all(torch.equal(a, b) for a, b in zip(before, after, strict=True))


def test_frozen_checkpoint_of_the_wrong_size_is_refused(tmp_path):
    LocalTrainer(small_run(episodes=8, checkpoint_every=0), tmp_path / "src").train()
    ckpt = tmp_path / "src" / "checkpoints" / "ckpt-00000008.pt"
    run = small_run(
        scenario=ScenarioConfig(n_red=3, n_blue=2, max_steps=30),
        red=FrozenTeam(checkpoint=str(ckpt)),
        episodes=8,
    )
    with pytest.raises(ValueError, match="holds a 2-UAV team"):
        LocalTrainer(run)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        LocalTrainer(small_run(red=FrozenTeam(checkpoint=str(tmp_path / "nope.pt"))))


@pytest.mark.parametrize(
    ("field", "saved", "other"),
    [("slot_order", "index", "nearest"), ("action_mode", "roll_rate", "heading")],
)
def test_frozen_checkpoint_of_another_slot_order_or_action_mode_is_refused(
    tmp_path, field, saved, other
):
    LocalTrainer(small_run(episodes=8, checkpoint_every=0), tmp_path / "src").train()
    ckpt = tmp_path / "src" / "checkpoints" / "ckpt-00000008.pt"
    changed = SCEN.model_copy(update={field: other})
    run = small_run(scenario=changed, red=FrozenTeam(checkpoint=str(ckpt)), episodes=8)
    with pytest.raises(ValueError, match=f"{field}='{saved}'.*{field}='{other}'"):
        LocalTrainer(run)
    # A checkpoint from before these fields existed holds the defaults, and loads.
    payload = checkpoint.load(ckpt)
    for team in payload["teams"].values():
        del team["spec"]["slot_order"], team["spec"]["action_mode"]
    old = tmp_path / "old.pt"
    torch.save(payload, old)
    trainer = LocalTrainer(small_run(red=FrozenTeam(checkpoint=str(old)), episodes=8))
    assert trainer.teams["red"].actor is not None


def test_a_checkpoint_file_that_is_not_ours_is_refused(tmp_path):
    bogus = tmp_path / "bogus.pt"
    bogus.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        checkpoint.load(bogus)


def test_diverging_run_stops_with_the_reason(tmp_path):
    run = small_run(
        red=MADDPGTeam(config=MADDPGConfig(actor_lr=1.0, critic_lr=1.0, grad_clip=0.0, **SMALL)),
        episodes=200,
        checkpoint_every=0,
    )
    trainer = LocalTrainer(run, tmp_path)
    original = trainer.buffer.sample

    def poisoned(n, rng=None):
        s = original(n, rng)
        s["rewards"] = np.full_like(s["rewards"], np.inf)
        return s

    trainer.buffer.sample = poisoned  # type: ignore[method-assign]
    result = trainer.train()
    assert result.stopped_reason is not None and "diverged" in result.stopped_reason
    assert result.episodes < 200


def test_presets_reproduce_table_1():
    run = preset("paper-maddpg")
    c = run.red.config
    assert (c.actor_lr, c.critic_lr, c.gamma, c.tau, c.batch_size, c.hidden) == (
        0.01,
        0.001,
        0.95,
        0.01,
        512,
        (128, 128),
    )
    assert run.episodes == 6000 and run.replay.capacity == 1_000_000
    assert run.scenario.max_steps == 100 and run.checkpoint_every == 500
    assert preset("masac-vs-maddpg").red.kind == "masac"
    assert preset("masac-vs-maddpg").blue.kind == "maddpg"
    with pytest.raises(ValueError, match="preset must be one of"):
        preset("paper-ppo")


def test_the_mappo_presets_are_the_recipes_docs_agents_md_measured():
    for name, rung in (("mappo-vs-greedy", "greedy"), ("mappo-vs-tactical", "tactical")):
        run = preset(name)
        red = run.red.config
        assert (red.network, red.lr_final_fraction, red.max_log_std) == ("mlp", 0, 0)
        assert (red.hidden, red.segment_steps, red.entropy_coef) == ((64, 64), 32, 0.01)
        assert run.episodes == 150_000 and red.lr_anneal_steps == 15_000_000
        assert run.n_battles == 256 and run.blue.name == rung
        assert red.teacher is None
    # The league's red team: the same recipe, taught by tactical for its first 6M steps
    # (docs/league.md, "The taught league").
    league = preset("league-mappo").red.config
    assert (league.lr_final_fraction, league.max_log_std, league.teacher) == (0, 0, "tactical")
    assert (league.teacher_weight, league.teacher_decay_steps) == (1.0, 6_000_000)
    assert league.teacher_dims == ("turn", "thrust", "jammer")


def test_prioritized_replay_gets_td_error_priorities(tmp_path):
    run = small_run(replay={"capacity": 5000, "prioritized": True}, episodes=8, checkpoint_every=0)
    trainer = LocalTrainer(run)
    trainer.train()
    p = trainer.buffer.priorities()
    assert len(p) == len(trainer.buffer) and np.unique(np.round(p, 6)).size > 10


def test_importance_weights_scale_the_critic_loss():
    from agents.losses import maddpg_critic_loss

    q, y, mask = torch.ones(1, 2), torch.zeros(1, 2), torch.ones(1, 2)
    plain, _ = maddpg_critic_loss(q, y, mask)
    weighted, _ = maddpg_critic_loss(q, y, mask, torch.tensor([1.0, 0.0]))
    assert plain.item() == 1.0 and weighted.item() == 0.5


def test_resume_drops_metrics_rows_written_after_the_checkpoint(tmp_path):
    run = small_run()
    LocalTrainer(run, tmp_path).train(stop_at=16)  # checkpoints at 8 and 16, 16 rows
    payload = checkpoint.load(tmp_path / "checkpoints" / "ckpt-00000008.pt")
    resumed = LocalTrainer(run, tmp_path)
    resumed.restore(payload)
    rows = (tmp_path / "metrics.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 8
    resumed.train()
    rows = (tmp_path / "metrics.csv").read_text().strip().splitlines()
    assert [int(r.split(",")[0]) for r in rows[1:]] == list(range(1, 25))


def test_old_checkpoints_are_pruned_but_stages_and_other_files_stay(tmp_path):
    run = small_run(episodes=40, keep_checkpoints=1, keep_checkpoint_every=16)
    (tmp_path / "checkpoints").mkdir(parents=True)
    (tmp_path / "checkpoints" / "notes.txt").write_text("mine")
    trainer = LocalTrainer(run, tmp_path)
    trainer.train(stop_at=32)
    names = sorted(p.name for p in (tmp_path / "checkpoints").iterdir())
    # Saved at 8, 16, 24, 32: the newest, and the first at or after each multiple of 16.
    assert names == ["ckpt-00000016.pt", "ckpt-00000032.pt", "notes.txt"]
    # Retention is not part of the run: a resume may change it.
    resumed = LocalTrainer(run.model_copy(update={"keep_checkpoints": 2}), tmp_path / "b")
    resumed.restore(checkpoint.load(tmp_path / "checkpoints" / "ckpt-00000032.pt"))
    assert resumed.train().episodes == 40
    names = sorted(p.name for p in (tmp_path / "b" / "checkpoints").iterdir())
    assert names == ["ckpt-00000040.pt"]


def test_prune_keeps_the_first_checkpoint_past_each_stage(tmp_path):
    for e in (61, 124, 183, 245, 300):
        (tmp_path / f"ckpt-{e:08d}.pt").write_bytes(b"x")
    gone = checkpoint.prune(tmp_path, keep=1, keep_every=120)
    assert sorted(p.name for p in gone) == ["ckpt-00000061.pt", "ckpt-00000183.pt"]
    assert checkpoint.prune(tmp_path, keep=0) == []  # 0 keeps everything


def test_a_run_folders_checkpoints_are_found_by_their_episode(tmp_path):
    """agents.checkpoint owns the run folder's checkpoint names: every reader uses it."""
    assert run_folder.latest(tmp_path) is None and run_folder.by_episode(tmp_path) == {}
    for e in (900, 12_000, 5):
        run_folder.path_for(tmp_path, e).parent.mkdir(exist_ok=True)
        run_folder.path_for(tmp_path, e).write_bytes(b"x")
    for other in ("ckpt-latest.pt", "notes.txt", "ckpt-00000007.pt.tmp"):  # not checkpoints
        (tmp_path / run_folder.CHECKPOINTS / other).write_bytes(b"x")
    found = run_folder.by_episode(tmp_path)
    assert list(found) == [5, 900, 12_000]
    assert found[900].name == "ckpt-00000900.pt" == run_folder.file_name(900)
    assert run_folder.latest(tmp_path) == tmp_path / "checkpoints" / "ckpt-00012000.pt"
    assert all(run_folder.episode_of(p) == e for e, p in found.items())
    assert re.fullmatch(run_folder.NAME_PATTERN, run_folder.file_name(12_000))
    assert not re.fullmatch(run_folder.NAME_PATTERN, "ckpt-latest.pt")


def test_a_checkpoint_from_before_a_field_existed_still_resumes(tmp_path):
    run = small_run()
    LocalTrainer(run, tmp_path).train(stop_at=8)
    payload = checkpoint.load(tmp_path / "checkpoints" / "ckpt-00000008.pt")
    saved = json.loads(payload["run_config"])
    del saved["keep_checkpoints"], saved["red"]["config"]["precision"]  # as an older release
    payload["run_config"] = json.dumps(saved)
    resumed = LocalTrainer(run, tmp_path / "b")
    resumed.restore(payload)
    assert resumed.train().episodes == run.episodes


def test_a_scripted_curriculum_ramps_with_environment_steps_and_resumes_exactly(tmp_path):
    ramp = ScriptedTeam(name="greedy", strength=0.9, strength_start=0.1, ramp_steps=160)
    assert [ramp.strength_at(s) for s in (0, 80, 160, 10**6)] == pytest.approx([0.1, 0.5, 0.9, 0.9])
    assert ScriptedTeam(name="greedy", strength=0.7).strength_at(10**6) == 0.7
    run = small_run(blue=ramp)
    trainer = LocalTrainer(run, tmp_path / "a")
    blue = trainer.teams["blue"]
    assert blue.policy.strength == pytest.approx(0.1)
    seen = []
    for _ in range(12):
        trainer.collect()
        seen.append((trainer.env_steps, blue.policy.strength))
    assert all(s == pytest.approx(ramp.strength_at(steps)) for steps, s in seen)
    # A resumed run plays the same curriculum from where it stopped.
    straight = LocalTrainer(run, tmp_path / "b").train()
    first = LocalTrainer(run, tmp_path / "c")
    first.train(stop_at=8)
    resumed = LocalTrainer(run, tmp_path / "d")
    resumed.restore(checkpoint.load(tmp_path / "c" / "checkpoints" / "ckpt-00000008.pt"))
    assert resumed.teams["blue"].policy.strength == pytest.approx(
        ramp.strength_at(resumed.env_steps)
    )
    again = resumed.train()
    a = [(r.episode, r.red_return, r.blue_return) for r in straight.history]
    assert a == [(r.episode, r.red_return, r.blue_return) for r in again.history]


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"strength_start": 0.2}, "ramp_steps must be at least 1 when strength_start is set"),
        ({"strength_start": 1.5, "ramp_steps": 10}, "strength_start"),
        ({"ramp_steps": -1}, "ramp_steps"),
    ],
)
def test_a_bad_curriculum_is_refused_with_the_field_named(kw, message):
    with pytest.raises(ValueError, match=message):
        ScriptedTeam(name="greedy", **kw)


def test_teachers_label_the_states_their_team_meets_and_a_taught_run_resumes_exactly(tmp_path):
    from envs.scripted import make_policy

    run = small_run(
        red=MASACTeam(config=MASACConfig(teacher="greedy", **SMALL)),
        blue=MADDPGTeam(config=MADDPGConfig(teacher="tactical", teacher_weight=0.5, **SMALL)),
    )
    assert run.teacher_actions and not small_run().teacher_actions
    trainer = LocalTrainer(run)
    assert trainer.buffer.teacher
    for _ in range(3):
        state = trainer.runner.state
        expected = np.concatenate(
            [
                make_policy(rung)(state, SCEN, team, None)
                for rung, team in (("greedy", "red"), ("tactical", "blue"))
            ],
            axis=1,
        )
        trainer.collect()
        labels = trainer.runner.pending["teacher"]
        np.testing.assert_allclose(labels, np.where(state.alive[..., None], expected, 0.0))
    trainer = LocalTrainer(run, tmp_path / "a")
    straight = trainer.train()
    assert {"imitation_loss", "teacher_kept"} <= set(trainer.last_metrics["red"])
    assert trainer.last_metrics["blue"]["teacher_weight"] == 0.5
    first = LocalTrainer(run, tmp_path / "b")
    first.train(stop_at=8)
    resumed = LocalTrainer(run, tmp_path / "c")
    resumed.restore(checkpoint.load(tmp_path / "b" / "checkpoints" / "ckpt-00000008.pt"))
    again = resumed.train()
    a = [(r.episode, r.red_return, r.blue_return, r.red_critic_loss) for r in straight.history]
    assert a == [(r.episode, r.red_return, r.blue_return, r.red_critic_loss) for r in again.history]


def test_an_off_policy_teacher_stops_labelling_once_its_weight_has_decayed(monkeypatch):
    """Past the decay's end the rung is not run and the transitions carry NaN, "unlabelled"
    (the learner leaves those out of its teacher term: tests/test_learners.py); a team
    without a teacher keeps its zeros."""
    decay = 3 * 16  # three steps of 16 battles
    run = small_run(
        red=MADDPGTeam(config=MADDPGConfig(teacher="tactical", teacher_decay_steps=decay, **SMALL)),
        n_battles=16,
    )
    trainer = LocalTrainer(run)
    red = trainer.runner.teams["red"]
    calls = []
    teach = red.teach
    monkeypatch.setattr(red, "teach", lambda *a: calls.append(1) or teach(*a))
    labelled = []
    for _ in range(6):
        trainer.collect()
        labels, active = trainer.runner.pending["teacher"], trainer.runner.pending["active"]
        red_labels = labels[:, :2][active[:, :2]]  # red's live UAVs: a step labels all or none
        labelled.append(bool(np.isfinite(red_labels).all()))
        assert labelled[-1] or np.isnan(red_labels).all()
        assert (labels[:, 2:] == 0).all()  # blue has no teacher
    # Labelled while the weight is above 0 (before 48 steps), then never again.
    assert labelled == [True, True, True, False, False, False]
    assert len(calls) == 3


# -- on-policy teams (MAPPO, IPPO) in the single-process trainer -------------------------------


def ppo_run(teacher: str | None = None, decay: int = 0, **kw) -> RunConfig:
    from agents.ppo_config import MAPPOConfig
    from agents.run_config import MAPPOTeam

    algo = MAPPOConfig(
        hidden=(16, 16), segment_steps=7, epochs=2, teacher=teacher, teacher_decay_steps=decay
    )
    mappo = MAPPOTeam(config=algo)
    return small_run(**{"red": mappo, "episodes": 40, "checkpoint_every": 10, **kw})


@pytest.mark.parametrize("teacher", [None, "tactical"])
def test_mappo_against_maddpg_resumes_exactly_in_the_middle_of_a_segment(tmp_path, teacher):
    # The teacher's weight reaches 0 at 600 of the run's 1200 steps, after the checkpoint
    # resumed from: the resume crosses the end of the labels.
    run = ppo_run(teacher, decay=600)
    straight = LocalTrainer(run, tmp_path / "a")
    result = straight.train()
    assert result.updates["red"] > 0 and result.updates["blue"] > 0
    assert straight.env_steps > 600 and "imitation_loss" not in straight.last_metrics["red"]
    last = straight.runner.recorders["red"]
    assert last.recorded > 0 and not last.labelled  # the segment in progress is unlabelled
    first = LocalTrainer(run, tmp_path / "b")
    first.train(stop_at=10)
    assert first.env_steps < 600
    assert ("imitation_loss" in first.last_metrics["red"]) == (teacher is not None)
    assert 0 < first.runner.recorders["red"].recorded < 7  # a segment is in progress
    # The labels of a segment in progress are part of the checkpoint (the exact resume).
    assert ("teacher" in first.runner.recorders["red"].state_dict()) == (teacher is not None)
    payload = checkpoint.load(sorted((tmp_path / "b" / "checkpoints").glob("ckpt-*.pt"))[0])
    resumed = LocalTrainer(run, tmp_path / "c")
    resumed.restore(payload)
    again = resumed.train()
    a = [(r.episode, r.red_return, r.red_critic_loss, r.blue_critic_loss) for r in result.history]
    b = [(r.episode, r.red_return, r.red_critic_loss, r.blue_critic_loss) for r in again.history]
    assert a == b
    assert all(
        torch.equal(x, y)
        for x, y in zip(weights(straight, "red"), weights(resumed, "red"), strict=True)
    )
    # Checkpoints record the training wall time, summed over the resume.
    final = checkpoint.load(sorted((tmp_path / "c" / "checkpoints").glob("ckpt-*.pt"))[-1])
    assert 0 < payload["wall_s"] < final["wall_s"]


def test_an_on_policy_teacher_labels_the_states_its_team_meets_in_its_segments():
    from envs.scripted import make_policy

    run = ppo_run("tactical", decay=1000)
    assert not run.teacher_actions  # the labels go into the segments, not into a replay
    trainer = LocalTrainer(run)
    runner, want = trainer.runner, []
    for _ in range(7):  # one segment
        state = runner.state
        want.append(make_policy("tactical")(state, SCEN, "red", None))
        runner.step(explore=True)
    (segment,) = runner.take_segments()
    assert segment.teacher is not None
    np.testing.assert_allclose(segment.teacher, np.stack(want), atol=1e-6)
    assert np.abs(segment.teacher).max() > 0.1  # not a zero placeholder
    assert runner.seconds["scripted"] > 0  # the rung's time (both teams learn otherwise)
    # Once the learner's weight has decayed to 0, the next segment is not labelled and the
    # rung is not run; a segment in progress when it does stays labelled to its end.
    calls = []
    red = trainer.teams["red"]
    rung = red.teacher
    red.teacher = lambda *a: calls.append(1) or rung(*a)
    runner.step(explore=True)
    red.learner.env_steps = 1000  # the weight reaches 0 in the middle of this segment
    for _ in range(6):
        runner.step(explore=True)
    assert runner.take_segments()[0].teacher is not None
    for _ in range(7):
        runner.step(explore=True)
    assert runner.take_segments()[0].teacher is None
    assert len(calls) == 7  # the rung ran for the labelled segment only
    # Without a teacher, nothing is labelled (and nothing is computed for it).
    plain = LocalTrainer(ppo_run()).runner
    for _ in range(7):
        plain.step(explore=True)
    assert plain.take_segments()[0].teacher is None
    assert plain.seconds["scripted"] == 0.0


def test_ippo_self_play_and_a_frozen_mappo_team(tmp_path):
    from agents.ppo_config import IPPOConfig
    from agents.run_config import IPPOTeam

    ippo = IPPOTeam(config=IPPOConfig(hidden=(16, 16), segment_steps=7, epochs=1))
    result = LocalTrainer(ppo_run(red=ippo, blue=ippo, episodes=16), tmp_path / "ippo").train()
    assert result.updates["red"] > 0 and result.updates["blue"] > 0
    LocalTrainer(ppo_run(episodes=16, checkpoint_every=0), tmp_path / "src").train()
    ckpt = tmp_path / "src" / "checkpoints" / "ckpt-00000016.pt"
    trainer = LocalTrainer(
        small_run(red=FrozenTeam(checkpoint=str(ckpt)), episodes=8, checkpoint_every=0),
        tmp_path / "frozen",
    )
    frozen = trainer.teams["red"].actor
    assert frozen is not None and frozen.config.algorithm == "mappo"
    before = [p.detach().clone() for p in frozen.actor.parameters()]
    trainer.train()
    assert all(torch.equal(a, b) for a, b in zip(before, frozen.actor.parameters(), strict=True))


@pytest.mark.parametrize(
    ("red", "extra", "message"),
    [
        ({"kind": "mappo", "config": {"epochs": 0}}, {}, r"epochs.*between 1 and 100"),
        ({"kind": "mappo", "config": {"clip_ratio": -1}}, {}, r"clip_ratio"),
        ({"kind": "mappo", "config": {"lr": 0.1}}, {}, r"(?s)lr.*Extra inputs"),
        ({"kind": "ippo", "config": {"value_input": "state"}}, {}, r"(?s)value_input.*Extra"),
        ({"kind": "mappo", "config": {"value_input": "global"}}, {}, r"value_input"),
        (
            {"kind": "mappo", "config": {"teacher": "ace"}},
            {},
            r"(?s)teacher.*'greedy' or 'tactical'",
        ),
        (
            {"kind": "ippo", "config": {"teacher": "greedy", "teacher_dims": ["turn", "turn"]}},
            {},
            r"teacher_dims must name each of turn, thrust, jammer at most once",
        ),
        (
            {"kind": "mappo", "config": {"segment_steps": 100}},
            {"episodes": 10, "n_battles": 16, "scenario": {"max_steps": 50}},
            r"segment_steps=100 does not fit the episode budget.*at least 32 episodes.*"
            r"at most 49",
        ),
        (
            {"kind": "mappo", "config": {"segment_steps": 8}},
            {"blue": {"kind": "mappo", "config": {"segment_steps": 16}}},
            r"segment_steps must be equal.*8 and 16",
        ),
    ],
)
def test_bad_on_policy_fields_are_refused_with_the_field_named(red, extra, message):
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match=message):
        RunConfig.model_validate({"red": red, **extra})


def test_a_large_team_trains_on_its_nearest_k_slots(tmp_path):
    from agents.evaluate import LearnerPolicy, evaluate
    from envs.scripted import make_policy

    scen = ScenarioConfig(n_red=12, n_blue=12, max_steps=20, obs_k=4)
    run = RunConfig(
        scenario=scen,
        red={"kind": "mappo", "config": {"hidden": [16, 16], "segment_steps": 8, "epochs": 1}},
        blue={"kind": "scripted", "name": "greedy"},
        episodes=16,
        n_battles=8,
        checkpoint_every=0,
    )
    trainer = LocalTrainer(run, tmp_path)
    assert trainer.teams["red"].spec.obs_dim == 10 + 4 * 7 + 4 * 9
    assert trainer.train().updates["red"] > 0
    # Both sides, the blue one mirrored, on the k-slot observations.
    result = evaluate(LearnerPolicy(trainer.teams["red"].learner), make_policy("greedy"), scen, 4)
    assert result.total.episodes == 8
