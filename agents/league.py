"""An opponent pool for blue: its members, their live results, sampling, admission, eviction.

    league = League(run.league)                   # the book: one per run
    player = LeaguePlayer(spec, cfg, main=red)     # the acting side: one per rollout loop
    player.sync(league.probabilities(), league.playable)
    ...
    league.record(episode.opponent, episode.red_outcome)

The **book** (``League``) keeps the members in joining order, each with the learning team's
(red's) wins, draws and losses against it, all-time and over its last ``window`` battles, and
decides who plays: ``probabilities()`` gives each member's share of the next battles. It takes
snapshots of the learning team on a schedule (``offer``), admits or refuses them (the gate),
evicts when the pool is full, and writes every join and leave as an event. It holds the
snapshots' weights, so a checkpoint of the book restores the pool exactly.

The **player** (``LeaguePlayer``) is blue's controller in a rollout loop: each battle has its
opponent, drawn when the battle starts from the book's latest probabilities, and one step
acts member by member on the battles each plays (a loop over at most ``max_members`` members,
never over battles). A snapshot was trained as red: it plays blue through the east-west
mirror, as evaluation plays a side swap.

Members: ``latest`` (the learning team itself, its current weights), ``anchor:<rung>``
(scripted), ``frozen:<n>`` (a checkpoint of another run) and ``snapshot:<episode>``.
Sampling (``docs/league.md``): ``latest_share`` of the battles go to ``latest``,
``anchor_share`` to the anchors, the rest to the past members (snapshots and frozen); a share
whose group is empty goes to the anchors, then to ``latest``. Within a group the ``sampler``
decides: evenly, the newest, or PFSP, a weight ``f(p)`` of red's live score p against each
member (wins plus half the draws, with one win and one loss of prior).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from agents import checkpoint
from agents.batch import TeamSpec
from agents.learner import TeamLearner
from agents.run_config import LeagueTeam
from envs.config import ScenarioConfig
from envs.observations import ACTION_MIRROR, mirror_signs
from envs.scripted import ScriptedPolicy, act_in_groups, make_policy
from envs.state import BattleState

if TYPE_CHECKING:
    import torch

log = logging.getLogger(__name__)

LATEST = "latest"
# Admission matches play on seeds from here on (the run's episode count added), apart from
# the training streams and from the held-out evaluation seeds of docs/ (9000-9100).
GATE_SEED = 1_000_000

WEIGHTINGS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "hard": lambda p: (1.0 - p) ** 2,  # AlphaStar's f_hard: the members red cannot beat
    "linear": lambda p: 1.0 - p,
    "variance": lambda p: p * (1.0 - p),  # AlphaStar's f_var: the even matches
    "even": lambda p: np.ones_like(p),
}


@dataclass
class Member:
    """One member of the pool, with the learning team's results against it."""

    id: str
    kind: str  # "latest" | "anchor" | "frozen" | "snapshot"
    joined: int  # the run's episode count when it joined
    window: int
    wins: int = 0
    draws: int = 0
    losses: int = 0
    recent: deque[int] = field(default_factory=deque)  # red's last outcomes, +1 / 0 / -1
    admission: dict[str, float] = field(default_factory=dict)  # gate scores when it joined

    def record(self, outcome: int) -> None:
        if outcome > 0:
            self.wins += 1
        elif outcome < 0:
            self.losses += 1
        else:
            self.draws += 1
        self.recent.append(int(outcome))
        while len(self.recent) > self.window:
            self.recent.popleft()

    @property
    def games(self) -> int:
        return self.wins + self.draws + self.losses

    @property
    def score(self) -> float:
        """Red's live score against it: (wins + draws/2 + 1) / (battles + 2), recent ones."""
        r = np.asarray(self.recent, dtype=np.float64)
        return float(((r > 0).sum() + 0.5 * (r == 0).sum() + 1.0) / (len(r) + 2.0))

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "kind": self.kind,
            "joined": self.joined,
            "wins": self.wins,
            "draws": self.draws,
            "losses": self.losses,
            "recent": list(self.recent),
            "admission": dict(self.admission),
        }


class League:
    """The pool of one run: members, results, sampling, snapshots, admission and eviction."""

    def __init__(self, cfg: LeagueTeam) -> None:
        self.cfg = cfg
        self.members: dict[str, Member] = {}
        self.weights: dict[str, dict[str, np.ndarray]] = {}  # snapshot id -> actor weights
        # Weights of snapshots that left since the last offer: battles that were already
        # playing one finish against it (a battle is far shorter than a snapshot period).
        self.retired: dict[str, dict[str, np.ndarray]] = {}
        self.events: list[dict[str, Any]] = []
        self.departed: dict[str, Member] = {}  # members that left, with their results
        self.next_snapshot: int | None = cfg.snapshot_every or None
        self._join(LATEST, "latest", 0)
        for rung in cfg.anchors:
            self._join(f"anchor:{rung}", "anchor", 0)
        for k, _ in enumerate(cfg.frozen):
            self._join(f"frozen:{k}", "frozen", 0)

    # -- membership ---------------------------------------------------------------------
    def _join(self, member_id: str, kind: str, episode: int, **extra: Any) -> Member:
        m = Member(member_id, kind, episode, self.cfg.window, **extra)
        self.members[member_id] = m
        if kind in ("snapshot", "frozen"):
            self.events.append({"event": "join", "member": member_id, "episode": episode})
        return m

    def _leave(self, member_id: str, episode: int, reason: str) -> None:
        self.departed[member_id] = self.members.pop(member_id)
        if member_id in self.weights:  # battles already against it finish against it
            self.retired[member_id] = self.weights.pop(member_id)
        self.events.append(
            {"event": "leave", "member": member_id, "episode": episode, "reason": reason}
        )

    @property
    def pool_size(self) -> int:
        """Members counted against ``max_members``: all but ``latest``."""
        return len(self.members) - 1

    @property
    def playable(self) -> dict[str, dict[str, np.ndarray]]:
        """The weights a player may need: the members' and the just-retired ones'."""
        return {**self.retired, **self.weights}

    def by_kind(self, *kinds: str) -> list[Member]:
        return [m for m in self.members.values() if m.kind in kinds]

    def frozen_checkpoint(self, member_id: str) -> str:
        return self.cfg.frozen[int(member_id.split(":")[1])].checkpoint

    def check_files(self, episode: int) -> list[dict[str, Any]]:
        """Drop the frozen members whose checkpoint file has vanished; the events."""
        seen = len(self.events)
        for m in self.by_kind("frozen"):
            path = self.frozen_checkpoint(m.id)
            if not os.path.isfile(path):
                self.drop(m.id, episode, f"its checkpoint {path} vanished")
        return self.events[seen:]

    def drop(self, member_id: str, episode: int, reason: str) -> None:
        """Take a member out of the pool (its file vanished, say); the run goes on."""
        if member_id in self.members and member_id != LATEST:
            log.warning("league member %s dropped: %s", member_id, reason)
            self._leave(member_id, episode, reason)

    # -- results and sampling ----------------------------------------------------------
    def record(self, member_id: str, red_outcome: int) -> None:
        """A finished battle against ``member_id`` (counted for it even after it left)."""
        m = self.members.get(member_id) or self.departed.get(member_id)
        if m is not None:
            m.record(red_outcome)
        else:
            log.warning("a battle against %r, which the league never had", member_id)

    def _within(self, group: list[Member]) -> np.ndarray:
        if self.cfg.sampler == "uniform" or (
            self.cfg.sampler == "latest" and group[0].kind == "anchor"
        ):
            w = np.ones(len(group))
        elif self.cfg.sampler == "latest":
            newest = max(range(len(group)), key=lambda i: (group[i].joined, i))
            w = np.zeros(len(group))
            w[newest] = 1.0
        else:
            p = np.array([m.score for m in group])
            w = WEIGHTINGS[self.cfg.pfsp_weighting](p)
            if not w.sum() > 0:
                w = np.ones(len(group))
        return w / w.sum()

    def probabilities(self) -> dict[str, float]:
        """Each member's share of the next battles (they sum to 1)."""
        cfg = self.cfg
        anchors, past = self.by_kind("anchor"), self.by_kind("snapshot", "frozen")
        mass = {"latest": cfg.latest_share, "anchor": cfg.anchor_share}
        mass["past"] = max(0.0, 1.0 - mass["latest"] - mass["anchor"])
        if not past:
            mass["anchor" if anchors else "latest"] += mass.pop("past")
        if not anchors:
            mass["latest"] += mass.pop("anchor")
        probs = {m: 0.0 for m in self.members}
        probs[LATEST] = mass["latest"]
        for key, group in (("anchor", anchors), ("past", past)):
            if group and mass.get(key, 0.0) > 0:
                for m, w in zip(group, self._within(group), strict=True):
                    probs[m.id] = mass[key] * float(w)
        total = sum(probs.values())
        return {k: v / total for k, v in probs.items()}

    # -- snapshots ---------------------------------------------------------------------
    def snapshot_due(self, episodes: int) -> bool:
        return self.next_snapshot is not None and episodes >= self.next_snapshot

    def previous_snapshot(self) -> str | None:
        snaps = self.by_kind("snapshot")
        return snaps[-1].id if snaps else None

    def offer(
        self,
        episode: int,
        weights: dict[str, np.ndarray],
        scores: dict[str, float] | None = None,
    ) -> tuple[str | None, list[str]]:
        """A snapshot of the learning team at ``episode``: (its id if admitted, the ids
        evicted to make room).  ``scores`` are its admission match scores (the gate's:
        ``previous`` against the last snapshot, ``anchor:<rung>`` against each anchor)."""
        every = self.cfg.snapshot_every
        self.next_snapshot = (episode // every + 1) * every
        self.retired = {}
        member_id = f"snapshot:{episode}"
        if self.cfg.gate == "beats_previous" and scores is not None:
            refused = self._refusal(scores)
            if refused:
                self.events.append(
                    {"event": "refused", "member": member_id, "episode": episode, "reason": refused}
                )
                return None, []
        evicted = []
        while self.pool_size + 1 > self.cfg.max_members:
            out = self._evictee()
            self._leave(out, episode, "evicted: the pool is full and red beats it most")
            evicted.append(out)
        self._join(member_id, "snapshot", episode, admission=dict(scores or {}))
        self.weights[member_id] = {k: np.array(v, copy=True) for k, v in weights.items()}
        return member_id, evicted

    def _refusal(self, scores: dict[str, float]) -> str | None:
        if "previous" in scores and scores["previous"] < 0.5:
            return f"scores {scores['previous']:.3f} against the previous snapshot (below 0.5)"
        prev = self.previous_snapshot()
        before = self.members[prev].admission if prev else {}
        for key, s in scores.items():
            if key.startswith("anchor:") and key in before:
                if s < before[key] - self.cfg.gate_tolerance:
                    return (
                        f"scores {s:.3f} against {key}, below the previous snapshot's "
                        f"{before[key]:.3f} by more than {self.cfg.gate_tolerance}"
                    )
        return None

    def _evictee(self) -> str:
        """The eviction rule: the snapshot red scores best against (the least to learn
        from), the oldest on a tie; never the newest snapshot (it has hardly played yet),
        and never an anchor or a frozen member."""
        snaps = self.by_kind("snapshot")
        candidates = snaps[:-1] if len(snaps) > 1 else snaps
        return max(candidates, key=lambda m: (round(m.score, 12), -m.joined)).id

    # -- reporting and checkpoints ----------------------------------------------------
    def table(self) -> list[dict[str, Any]]:
        """The members as ``GET /runs/{id}/league`` lists them."""
        probs = self.probabilities()
        rows = []
        for m in self.members.values():
            n = len(m.recent)
            rows.append(
                {
                    "id": m.id,
                    "kind": m.kind,
                    "joined_episode": m.joined,
                    "weight": probs[m.id],
                    "games": m.games,
                    "wins": m.wins,
                    "draws": m.draws,
                    "losses": m.losses,
                    "recent_games": n,
                    "score": m.score,
                }
            )
        return rows

    def state_dict(self) -> dict[str, Any]:
        """For a checkpoint (``agents.checkpoint``: strings and tensors only)."""
        return {
            "members": json.dumps([m.as_dict() for m in self.members.values()]),
            "departed": json.dumps([m.as_dict() for m in self.departed.values()]),
            "weights": {k: checkpoint.pack_arrays(w) for k, w in self.weights.items()},
            "retired": {k: checkpoint.pack_arrays(w) for k, w in self.retired.items()},
            "events": json.dumps(self.events),
            "next_snapshot": json.dumps(self.next_snapshot),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        def member(d: dict[str, Any]) -> Member:
            recent = deque(int(x) for x in d.pop("recent"))
            return Member(**d, window=self.cfg.window, recent=recent)

        self.members = {d["id"]: member(d) for d in json.loads(state["members"])}
        self.departed = {d["id"]: member(d) for d in json.loads(state["departed"])}
        self.weights = {k: checkpoint.unpack_arrays(w) for k, w in state["weights"].items()}
        self.retired = {k: checkpoint.unpack_arrays(w) for k, w in state["retired"].items()}
        self.events = list(json.loads(state["events"]))
        self.next_snapshot = json.loads(state["next_snapshot"])


def event_text(event: dict[str, Any]) -> str:
    """A league event as a line of the run's event log."""
    what = {"join": "joined", "leave": "left", "refused": "was refused"}[event["event"]]
    why = f": {event['reason']}" if event.get("reason") else ""
    return f"league: {event['member']} {what} at episode {event['episode']}{why}"


def take_snapshot(
    league: League,
    episode: int,
    weights: dict[str, np.ndarray],
    build: Callable[[dict[str, np.ndarray]], TeamLearner],
    cfg: ScenarioConfig,
    lock: contextlib.AbstractContextManager[Any] | None = None,
) -> list[dict[str, Any]]:
    """Offer the learning team's acting ``weights`` as a snapshot at ``episode``, playing
    the gate's admission matches first when there is a gate; the events it caused.  The
    book changes only inside ``lock`` (the matches play outside it)."""
    scores = None
    if league.cfg.gate == "beats_previous":
        prev = league.previous_snapshot()
        scores = admission_scores(
            build(weights),
            None if prev is None else build(league.weights[prev]),
            list(league.cfg.anchors),
            cfg,
            league.cfg.gate_battles,
            seed=GATE_SEED + episode,
        )
    with lock or contextlib.nullcontext():
        seen = len(league.events)
        league.offer(episode, weights, scores)
        return league.events[seen:]


def admission_scores(
    candidate: TeamLearner,
    previous: TeamLearner | None,
    anchors: list[str],
    cfg: ScenarioConfig,
    battles: int,
    seed: int,
) -> dict[str, float]:
    """The gate's matches: the candidate's score (wins + draws/2, both sides, ``battles``
    per side) against the previous snapshot and each anchor."""
    from agents.evaluate import LearnerPolicy, evaluate

    me = LearnerPolicy(candidate)
    rivals: dict[str, Any] = {} if previous is None else {"previous": LearnerPolicy(previous)}
    rivals.update({f"anchor:{rung}": make_policy(rung) for rung in anchors})
    scores = {}
    for key, rival in rivals.items():
        t = evaluate(me, rival, cfg, episodes=battles, seeds=(seed,)).total
        scores[key] = (t.wins + 0.5 * t.draws) / t.episodes
    return scores


# -- acting ------------------------------------------------------------------------------
class _Act:
    """How one member acts: on blue's observations (B', n, O) or on the battle states."""

    def __init__(
        self,
        learner: TeamLearner | None = None,
        policy: ScriptedPolicy | None = None,
    ) -> None:
        self.learner, self.policy = learner, policy


class SnapshotStack:
    """Several snapshots of one team, acting in one pass instead of one per member (a small
    network's call costs mostly its fixed overhead): the learner kind's own stacked module
    where it has one (``TeamLearner.stacked_greedy``: one batched matmul per layer), else
    the members' greedy policies (``TeamLearner.greedy_module``) with their weights
    stacked and mapped over the members (``torch.func.vmap``).

    The battles go in chunks of one width, each chunk one member's: with the stacked
    module a member may fill several (its weights gathered per chunk), so uneven shares
    are not padded to the largest (12 snapshots sharing 77 battles draw 4 to 13 each);
    under vmap, whose cost is its per-operation overhead, one chunk per member.  The
    learning team itself (``live``, the ``latest`` member) joins the stacked module as one
    more member whose weights are copied in whenever they have changed (at every update);
    under vmap it stays out, since its share (a fifth of the battles in
    ``league-mappo``) is several snapshots' shares and one chunk per member would pad every
    snapshot to it (``benchmarks/bench_league.py``)."""

    CHUNK_ROWS = 2  # a chunk's own cost (its weights gathered), in battles' worth of rows

    def __init__(
        self, ids: tuple[str, ...], learners: list[TeamLearner], live: TeamLearner | None = None
    ) -> None:
        import copy

        from torch.func import functional_call, stack_module_state, vmap

        self.snapshots = self.ids = ids
        self.device = learners[0].device
        self.live = None if live is None else live.greedy_module()
        # Its tensors, listed once (walking the module tree each step cost more than the
        # stacked pass's matmuls): updates and ``set_weights`` write into these same tensors.
        self._live_tensors = (
            () if self.live is None else (*self.live.parameters(), *self.live.buffers())
        )
        self._live_version: tuple[int, ...] = ()
        self.stacked = learners[0].stacked_greedy(learners + ([] if live is None else [live]))
        if self.stacked is not None:
            if live is not None:
                self.ids = (*ids, LATEST)
            return
        modules = [x.greedy_module() for x in learners]
        self.params, self.buffers = stack_module_state(modules)  # type: ignore[arg-type]
        base = copy.deepcopy(modules[0]).to("meta")

        def one(params: Any, buffers: Any, x: torch.Tensor) -> torch.Tensor:
            return functional_call(base, (params, buffers), (x,))  # type: ignore[no-any-return]

        self._call = vmap(one)

    def _refresh_live(self) -> None:
        """Copy the learning team's weights into the stack when they have changed since the
        last pass (an update or ``set_weights`` writes them in place, which bumps each
        tensor's version counter)."""
        assert self.live is not None and self.stacked is not None
        version = tuple(t._version for t in self._live_tensors)
        if version != self._live_version:
            self.stacked.load(len(self.ids) - 1, self.live)  # type: ignore[operator]
            self._live_version = version

    def chunk_width(self, counts: np.ndarray) -> int:
        """The chunk width for members with ``counts`` rows each: the largest count under
        vmap; with the stacked module the width w with the fewest rows run plus chunks'
        costs, ``chunks(w) * (w + CHUNK_ROWS)``."""
        top = int(counts.max())
        if self.stacked is None:
            return top
        widths = np.arange(1, top + 1)
        chunks = (-(-counts[None, :] // widths[:, None])).sum(axis=1)
        return int(widths[np.argmin(chunks * (widths + self.CHUNK_ROWS))])

    def _forward(self, owner: np.ndarray, x: torch.Tensor) -> torch.Tensor:
        """Actions (C, n, W, 3) for chunks of rows (C, n, W, O), chunk c played by member
        ``ids[owner[c]]``."""
        import torch

        sel = torch.as_tensor(owner, dtype=torch.long, device=self.device)
        if self.stacked is not None:
            if self.ids[-1] == LATEST:  # the learning team's weights as they are now
                self._refresh_live()
            return self.stacked(x, sel)  # type: ignore[no-any-return]
        if len(owner) == len(self.ids):  # the usual step: every member has battles
            params, buffers = self.params, self.buffers
        else:
            params = {k: v[sel] for k, v in self.params.items()}
            buffers = {k: v[sel] for k, v in self.buffers.items()}
        return self._call(params, buffers, x)  # type: ignore[no-any-return]

    def act(self, obs: np.ndarray, member: np.ndarray) -> np.ndarray:
        """Greedy actions (R, n, 3) for observations (R, n, O), row r played by member
        ``ids[member[r]]``."""
        import torch

        counts = np.bincount(member, minlength=len(self.ids))
        width = self.chunk_width(counts)
        per = -(-counts // width)  # each member's chunks
        owner = np.repeat(np.arange(len(self.ids)), per)
        order = np.argsort(member, kind="stable")
        rank = np.arange(len(order)) - (np.cumsum(counts) - counts)[member[order]]
        chunk = (np.cumsum(per) - per)[member[order]] + rank // width
        slot = rank % width
        x = np.zeros((len(owner), obs.shape[1], width, obs.shape[2]), np.float32)
        x[chunk, :, slot] = obs[order]
        with torch.no_grad():
            y = self._forward(owner, torch.as_tensor(x, device=self.device)).cpu().numpy()
        out = np.empty((len(order), obs.shape[1], y.shape[-1]), y.dtype)
        out[order] = y[chunk, :, slot]
        return out


class LeaguePlayer:
    """Blue in a rollout loop: each battle against its own member of the pool.

    ``main`` is the learning team's learner (the ``latest`` member acts with it, so it
    always has the current weights); ``build`` makes a member's learner from weights.
    """

    def __init__(
        self,
        cfg: ScenarioConfig,
        spec: TeamSpec,
        main: TeamLearner,
        build: Callable[[dict[str, np.ndarray]], TeamLearner],
        frozen: Callable[[str], TeamLearner],
        n_battles: int,
    ) -> None:
        self.cfg, self.spec, self.main = cfg, spec, main
        self.build, self.frozen = build, frozen
        self.signs = mirror_signs(cfg.max_team, cfg.obs_k, cfg.type_features)
        self.acts: dict[str, _Act] = {}
        self.ids: list[str] = []
        self.probs = np.zeros(0)
        self.assigned = np.full(n_battles, "", dtype=object)  # written by draw and resume only
        self._groups: tuple[np.ndarray, np.ndarray] | None = None  # its members and codes
        self.missing: set[str] = set()  # frozen members whose checkpoints are gone
        self._stack: SnapshotStack | None = None

    def _actor(self, member_id: str, weights: dict[str, dict[str, np.ndarray]]) -> _Act:
        if member_id == LATEST:
            return _Act(learner=self.main)
        if member_id.startswith("anchor:"):
            return _Act(policy=make_policy(member_id.split(":", 1)[1]))
        if member_id.startswith("frozen:"):
            return _Act(learner=self.frozen(member_id))
        return _Act(learner=self.build(weights[member_id]))

    def sync(
        self, probabilities: dict[str, float], weights: dict[str, dict[str, np.ndarray]]
    ) -> None:
        """Follow the book: new members get their policies (built once), members that
        left stop being drawn (battles already against one finish against it).  A frozen
        member whose checkpoint cannot be read any more is left out and reported in
        ``missing`` (the book drops it)."""
        for member_id in probabilities:
            if member_id not in self.acts and member_id not in self.missing:
                try:
                    self.acts[member_id] = self._actor(member_id, weights)
                except (OSError, ValueError) as exc:
                    if not member_id.startswith("frozen:"):
                        raise
                    log.warning("league member %s cannot play: %s", member_id, exc)
                    self.missing.add(member_id)
        self.ids = [m for m in probabilities if m in self.acts]
        probs = np.array([probabilities[m] for m in self.ids])
        self.probs = probs / probs.sum() if probs.sum() > 0 else np.full(len(probs), 1 / len(probs))
        playing = set(self.assigned)
        for gone in [m for m in self.acts if m not in probabilities and m not in playing]:
            del self.acts[gone]

    def draw(self, battles: np.ndarray, rng: np.random.Generator) -> None:
        """Opponents for the battles that start now (indices into the loop's battles)."""
        if len(battles):
            pick = rng.choice(len(self.ids), size=len(battles), p=self.probs)
            self.assigned[battles] = np.asarray(self.ids, dtype=object)[pick]
            self._groups = None

    def opponents(self, battles: np.ndarray) -> list[str]:
        return [str(x) for x in self.assigned[battles]]

    def act(self, obs: np.ndarray, state: BattleState, rng: np.random.Generator) -> np.ndarray:
        """Blue's actions (B, n, 3); ``obs`` is the joint observation (B, A, O).

        Members act in a fixed (sorted) order, so the random streams do not depend on the
        process; the snapshots act together in one batched pass over their stacked weights
        (``SnapshotStack``), each on its own battles, red itself with them where its kind
        stacks by hand and otherwise in its own call.
        """
        own = self.spec.own
        out = np.zeros((obs.shape[0], self.spec.n_agents, 3), dtype=np.float64)
        if self._groups is None:  # a sort of 256 strings: only after new draws
            self._groups = np.unique(self.assigned, return_inverse=True)
        ids, code = self._groups
        stack = self._snapshot_stack()
        place = {m: k for k, m in enumerate(stack.ids)} if stack is not None else {}
        in_stack = np.array([place.get(str(m), -1) for m in ids])
        rows = np.flatnonzero(in_stack[code] >= 0)
        if stack is not None and len(rows):
            mine = obs[rows, own] * self.signs
            out[rows] = stack.act(mine, in_stack[code[rows]]) * ACTION_MIRROR
        alone = [(m, np.flatnonzero(code == k)) for k, m in enumerate(ids) if in_stack[k] < 0]
        # The anchors first, as in the members' sorted order ("anchor:" before every other
        # kind), from one team view of all their battles.
        anchors = [(a.policy, idx) for m, idx in alone if (a := self.acts[m]).policy is not None]
        if anchors:
            policies, groups = zip(*anchors, strict=True)
            acts = act_in_groups(policies, groups, state, self.cfg, "blue", rng)
            for idx, act in zip(groups, acts, strict=True):
                out[idx] = act
        for member_id, idx in alone:
            learner = self.acts[member_id].learner
            if learner is None:
                continue
            mine_obs = obs[idx, own]
            if learner.spec.team == "blue":
                out[idx] = learner.act(mine_obs, False, rng)
            else:  # trained as red: the battle mirrored east-west, its turns mirrored back
                out[idx] = learner.act(mine_obs * self.signs, False, rng) * ACTION_MIRROR
        return out

    def _snapshot_stack(self) -> SnapshotStack | None:
        """The snapshots' greedy policies stacked, with red itself where its kind stacks by
        hand (rebuilt when the snapshots change)."""
        ids = tuple(sorted(m for m in self.acts if m.startswith("snapshot:")))
        if len(ids) < 2:
            return None
        if self._stack is None or self._stack.snapshots != ids:
            learners = [self.acts[m].learner for m in ids]
            self._stack = SnapshotStack(ids, [x for x in learners if x is not None], self.main)
        return self._stack

    def state_dict(self) -> dict[str, Any]:
        return {"assigned": [str(x) for x in self.assigned]}

    def load_state_dict(self, state: dict[str, Any], weights: dict[str, Any]) -> None:
        self.assigned = np.asarray(state["assigned"], dtype=object)
        self._groups = None
        for member_id in set(self.assigned):
            if member_id not in self.acts:
                self.acts[member_id] = self._actor(member_id, weights)
