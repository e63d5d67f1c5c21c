"""Radar, in-team communication and jamming (paper section 3.1, the three confrontation stages).

* Radar: i detects a live enemy j inside the circle of radius d_r; an enemy whose jammer is on
  radiates and is detected out to ``jam_detect_range`` (one cost of jamming).
* Communication: live allies within d_s are linked; a team's picture is the union of the
  detections over each connected component of that graph (transitive, not only neighbours).
* Jamming: a live UAV within d_in of an active enemy jammer is jammed this step; its range to
  every target reads ``r * (1 + e * (2u - 1))`` with u uniform in [0, 1) drawn per pair and step,
  so it cannot compute a reliable firing solution.  Bearings stay true.
"""

from __future__ import annotations

import numpy as np

from envs.aircraft import PerUav


def links(dist: np.ndarray, ally: np.ndarray, alive: np.ndarray, comm_range: PerUav) -> np.ndarray:
    """Direct communication links (B, A, A) between distinct live allies within d_s."""
    both = alive[:, :, None] & alive[:, None, :]
    return (dist <= comm_range) & ally[None] & both


def reach(adjacency: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """Transitive closure of the link graph, each live UAV reaching itself: (B, A, A) bool."""
    n = adjacency.shape[-1]
    linked = adjacency.copy()
    idx = np.arange(n)
    linked[:, idx, idx] = alive
    # Repeated squaring: after k rounds the matrix covers paths of up to 2^k links, so
    # ceil(log2 n) rounds reach every component; stop early once nothing changes.
    for _ in range(max(1, int(np.ceil(np.log2(max(n, 2)))))):
        f = linked.astype(np.float32)
        nxt = (f @ f) > 0
        if np.array_equal(nxt, linked):
            break
        linked = nxt
    return linked


def detections(
    dist: np.ndarray,
    enemy: np.ndarray,
    alive: np.ndarray,
    jam_on: np.ndarray,
    radar_range: PerUav,
    jam_detect_range: float,
) -> np.ndarray:
    """Radar detections (B, A, A): i's own radar sees live enemy j."""
    seen = (dist <= radar_range) | (jam_on[:, None, :] & (dist <= jam_detect_range))
    return seen & enemy[None] & alive[:, :, None] & alive[:, None, :]


def team_picture(det: np.ndarray, reach_: np.ndarray) -> np.ndarray:
    """Enemies (B, A, A) in i's picture: detected by anyone i's component reaches."""
    return (reach_.astype(np.float32) @ det.astype(np.float32)) > 0


def jammed_by(
    dist: np.ndarray, enemy: np.ndarray, alive: np.ndarray, jam_on: np.ndarray, jam_range: PerUav
) -> np.ndarray:
    """UAVs (B, A) within d_in of a live enemy whose jammer is on."""
    jammer = (alive & jam_on)[:, :, None]  # indexed [b, jammer, victim]
    hit = jammer & enemy[None] & (dist <= jam_range)
    return hit.any(axis=1) & alive


def measured_range(
    dist: np.ndarray, jammed: np.ndarray, noise: np.ndarray, range_error: float
) -> np.ndarray:
    """Range (B, A, A) as i measures it: true unless i is jammed (uniform multiplicative error)."""
    factor = 1.0 + range_error * (2.0 * noise - 1.0)
    return np.where(jammed[:, :, None], dist * factor, dist)
