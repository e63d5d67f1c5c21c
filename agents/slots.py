"""Networks whose size does not depend on the team sizes: set encoders over observation slots.

An observation (``envs.observations``) is the UAV's own block followed by K - 1 ally slots
and K enemy slots (or the nearest k of each), each slot the same features for a different
UAV.  An MLP on the flat vector has a first layer that grows with K and treats every slot as
a different input, although the slots are interchangeable.  Here each slot goes through one
small network shared by all slots of its kind (ally or enemy), and the slots' embeddings are
pooled by a masked mean and a masked max (empty slots, mask 0, count for nothing): a
permutation-invariant summary of a fixed width (Deep Sets, Zaheer et al. 2017; the pooled
entity encoders of OpenAI Five and of SMAC's set-based policies).  The summary and the own
block go through the head MLP.  No agent id: the UAV's type columns say what it is.

* :class:`ObsLayout`: where the own block and the slots lie in an observation.
* :class:`SetPool`: the per-element network and the masked mean and max.
* :class:`SlotNet`: an observation (..., O) to (..., out); what ``network="slots"`` puts in
  place of the MLP in MAPPO's and IPPO's actor and in IPPO's value.
* :class:`TeamSlotNet`: MAPPO's value on the whole team's observations (..., n * O): every
  member encoded as above, the members pooled again (down members, all zeros, left out).
* :class:`StateSlotNet`: MAPPO's value on the global state and the UAV's own observation:
  the state's per-UAV rows pooled per side (alive is their mask) beside the encoded
  observation.

The parameters depend only on the per-slot feature counts (which depend on the number of UAV
types, not on team sizes), so one set of weights runs any team size: trained at 5 vs 5 it
acts at 20 vs 20 or 64 vs 64.  Each element kind has its own running normalisation
(``agents.normalize``) whose statistics are taken over filled elements only.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from agents.batch import TeamSpec
from agents.networks import sequential
from agents.normalize import RunningNorm
from envs.observations import STATE_FEATURES, features, slot_counts


@dataclass(frozen=True)
class ObsLayout:
    """Widths and counts of an observation's parts: own block, ally slots, enemy slots."""

    own: int
    ally: int
    n_ally: int
    enemy: int
    n_enemy: int

    @classmethod
    def of(cls, spec: TeamSpec) -> ObsLayout:
        n_types = len(spec.type_names) if len(spec.type_names) > 1 else 0
        own, ally, enemy = features(n_types)
        n_ally, n_enemy = slot_counts(max(spec.n_agents, spec.n_opponents), spec.obs_k)
        layout = cls(len(own), len(ally), n_ally, len(enemy), n_enemy)
        if layout.dim != spec.obs_dim:
            raise ValueError(f"observation layout {layout} does not add up to {spec.obs_dim}")
        return layout

    @property
    def dim(self) -> int:
        return self.own + self.ally * self.n_ally + self.enemy * self.n_enemy

    def split(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Own (..., own), allies (..., n_ally, ally) and enemies (..., n_enemy, enemy)."""
        a = self.own + self.ally * self.n_ally
        lead = x.shape[:-1]
        return (
            x[..., : self.own],
            x[..., self.own : a].reshape(*lead, self.n_ally, self.ally),
            x[..., a:].reshape(*lead, self.n_enemy, self.enemy),
        )


class SetPool(nn.Module):
    """Elements (..., S, F) with a mask (..., S) to (..., 2 width): the masked mean and max
    of a shared per-element network's outputs; zeros where no element is filled."""

    def __init__(
        self, in_dim: int, width: int, activation: str, device: torch.device | None = None
    ) -> None:
        super().__init__()
        self.width = width
        self.norm = RunningNorm(in_dim, device=device)
        self.phi = sequential(in_dim, width, (width,), activation, device, torch.float32)
        self.act = nn.ReLU()

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        h = self.act(self.phi(self.norm(x)))  # (..., S, width), >= 0
        m = mask.unsqueeze(-1).to(h.dtype)
        hm = h * m
        mean = hm.sum(dim=-2) / m.sum(dim=-2).clamp(min=1.0)
        top = hm.amax(dim=-2) if x.shape[-2] > 0 else mean  # h >= 0: empties give 0
        return torch.cat([mean, top], dim=-1)

    @torch.no_grad()
    def update(self, x: Tensor, mask: Tensor) -> None:
        self.norm.update(x[mask])


class ObsEncoder(nn.Module):
    """An observation (..., O) to its fixed-width summary (..., own + 4 width)."""

    def __init__(
        self, layout: ObsLayout, width: int, activation: str, device: torch.device | None = None
    ) -> None:
        super().__init__()
        self.layout = layout
        self.own_norm = RunningNorm(layout.own, device=device)
        self.allies = SetPool(layout.ally, width, activation, device)
        self.enemies = SetPool(layout.enemy, width, activation, device)
        self.dim = layout.own + 4 * width

    def forward(self, x: Tensor) -> Tensor:
        own, allies, enemies = self.layout.split(x)
        return torch.cat(
            [
                self.own_norm(own),
                self.allies(allies, allies[..., 0] > 0),  # feature 0 is the slot's mask
                self.enemies(enemies, enemies[..., 0] > 0),
            ],
            dim=-1,
        )

    @torch.no_grad()
    def update(self, x: Tensor) -> None:
        own, allies, enemies = self.layout.split(x.reshape(-1, x.shape[-1]))
        live = own.abs().sum(dim=-1) > 0  # a down UAV's observation is all zeros
        self.own_norm.update(own[live])
        self.allies.update(allies, allies[..., 0] > 0)
        self.enemies.update(enemies, enemies[..., 0] > 0)


class _Headed(nn.Module):
    """An encoder and a head MLP; ``forward_ids`` ignores the ids (there is no agent id)."""

    encoder: ObsEncoder

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        hidden: tuple[int, ...],
        activation: str,
        device: torch.device | None,
    ) -> None:
        super().__init__()
        self.head = sequential(in_dim, out_dim, hidden, activation, device, torch.float32)

    def encode(self, x: Tensor) -> Tensor:
        raise NotImplementedError

    def forward(self, x: Tensor) -> Tensor:
        return self.head(self.encode(x))

    def forward_ids(self, x: Tensor, ids: Tensor) -> Tensor:
        return self.forward(x)


class SlotNet(_Headed):
    """Observation (..., O) -> (..., out): the slot encoder and a head MLP."""

    def __init__(
        self,
        layout: ObsLayout,
        out_dim: int,
        hidden: tuple[int, ...],
        width: int,
        activation: str,
        device: torch.device | None = None,
    ) -> None:
        encoder = ObsEncoder(layout, width, activation, device)
        super().__init__(encoder.dim, out_dim, hidden, activation, device)
        self.encoder = encoder

    def encode(self, x: Tensor) -> Tensor:
        return self.encoder(x)

    def update(self, x: Tensor) -> None:
        self.encoder.update(x)


class TeamSlotNet(_Headed):
    """The team's observations (..., n * O) -> (..., out): each member encoded, the live
    members pooled by mean and max."""

    def __init__(
        self,
        layout: ObsLayout,
        out_dim: int,
        hidden: tuple[int, ...],
        width: int,
        activation: str,
        device: torch.device | None = None,
    ) -> None:
        encoder = ObsEncoder(layout, width, activation, device)
        super().__init__(2 * encoder.dim, out_dim, hidden, activation, device)
        self.encoder, self.obs_dim = encoder, layout.dim

    def _members(self, x: Tensor) -> tuple[Tensor, Tensor]:
        members = x.reshape(*x.shape[:-1], -1, self.obs_dim)
        live = members[..., : self.encoder.layout.own].abs().sum(dim=-1) > 0
        return members, live

    def encode(self, x: Tensor) -> Tensor:
        members, live = self._members(x)
        h = self.encoder(members)  # (..., n, D)
        m = live.unsqueeze(-1).to(h.dtype)
        mean = (h * m).sum(dim=-2) / m.sum(dim=-2).clamp(min=1.0)
        top = torch.where(m > 0, h, torch.full_like(h, -1e9)).amax(dim=-2)
        top = torch.where(m.sum(dim=-2) > 0, top, torch.zeros_like(top))
        return torch.cat([mean, top], dim=-1)

    def update(self, x: Tensor) -> None:
        members, live = self._members(x)
        self.encoder.update(members[live])


class StateSlotNet(_Headed):
    """[global state, own observation] (..., S + O) -> (..., out): the own observation
    encoded, the state's per-UAV rows pooled for the team and for the enemies (alive is the
    first feature of a row), and the time left."""

    def __init__(
        self,
        layout: ObsLayout,
        spec: TeamSpec,
        out_dim: int,
        hidden: tuple[int, ...],
        width: int,
        activation: str,
        device: torch.device | None = None,
    ) -> None:
        encoder = ObsEncoder(layout, width, activation, device)
        self.row = len(STATE_FEATURES) + (len(spec.type_names) if len(spec.type_names) > 1 else 0)
        super().__init__(encoder.dim + 4 * width + 1, out_dim, hidden, activation, device)
        self.encoder = encoder
        # The team's rows and the enemies' are each one contiguous run of the state's rows.
        first, n = spec.first, spec.n_agents
        self.own_rows = slice(first, first + n)
        self.foe_rows = slice(first + n, None) if first == 0 else slice(0, first)
        self.n_uavs = spec.n_agents + spec.n_opponents
        self.team = SetPool(self.row, width, activation, device)
        self.foes = SetPool(self.row, width, activation, device)
        self.state_dim = spec.state_dim

    def _rows(self, state: Tensor) -> tuple[Tensor, Tensor]:
        rows = state[..., :-1].reshape(*state.shape[:-1], self.n_uavs, self.row)
        return rows[..., self.own_rows, :], rows[..., self.foe_rows, :]

    def pool_state(self, state: Tensor) -> Tensor:
        """The state's part of the encoding (..., 4 width + 1): both sides' rows pooled, and
        the time left."""
        team, foes = self._rows(state)
        return torch.cat(
            [self.team(team, team[..., 0] > 0), self.foes(foes, foes[..., 0] > 0), state[..., -1:]],
            dim=-1,
        )

    def encode(self, x: Tensor) -> Tensor:
        state, obs = x[..., : self.state_dim], x[..., self.state_dim :]
        return torch.cat([self.encoder(obs), self.pool_state(state)], dim=-1)

    def forward_split(self, obs: Tensor, state: Tensor) -> Tensor:
        """``forward`` on the team's observations (n, B, O) and one state per battle (B, S),
        without repeating the state per UAV: the state's rows are pooled once per battle,
        where ``forward`` on the concatenated inputs pools them once per UAV (the same
        values: tested)."""
        pooled = self.pool_state(state).unsqueeze(0).expand(obs.shape[0], -1, -1)
        return self.head(torch.cat([self.encoder(obs), pooled], dim=-1))

    def update(self, x: Tensor) -> None:
        x = x.reshape(-1, x.shape[-1])
        team, foes = self._rows(x[:, : self.state_dim])
        self.encoder.update(x[:, self.state_dim :])
        self.team.update(team, team[..., 0] > 0)
        self.foes.update(foes, foes[..., 0] > 0)
