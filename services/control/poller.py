"""The control plane's poller thread: a round every ``poll_interval_s``, sooner when woken.

    poller = PollLoop(interval, lease, poll_round=..., take_over=..., follow=...)
    poller.start(); poller.wake.set(); poller.stop()

While this replica holds the poll lease (``services.control.lease``) a round is the
manager's ``poll_round`` (admit pending runs, poll every host, the jobs); a replica that has
just gained the lease first takes the runs over (``take_over``: the poller before it is gone).
Without the lease it follows the store (``follow``).  A failed round is logged once per new
error and is what ``/healthz`` reports (``errors["loop"]``) until a round succeeds; the
poller never dies of one.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from services.control.lease import PollLease

logger = logging.getLogger(__name__)


class PollLoop:
    """The poller thread of one replica, and the errors of its polls."""

    def __init__(
        self,
        interval: float,
        lease: PollLease,
        *,
        poll_round: Callable[[], None],
        take_over: Callable[[], None],
        follow: Callable[[], None],
    ) -> None:
        self.interval = interval
        self.lease = lease
        self.poll_round = poll_round
        self.take_over = take_over
        self.follow = follow
        self.errors: dict[str, str] = {}  # "loop", or a run id: what failed now
        self.wake = threading.Event()  # set: the next round starts at once
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Start the thread."""
        self._thread = threading.Thread(target=self._loop, name="run-poller", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """End the thread after its round."""
        self._stopping.set()
        self.wake.set()
        if self._thread is not None:
            self._thread.join(timeout=30)

    def _loop(self) -> None:
        while not self._stopping.is_set():
            held = self.lease.held
            if self.lease.renew():
                if not held:  # the polling replica is gone: this one takes over
                    self.take_over()
                self.round()
            else:  # another replica polls: keep the views and this replica's jobs current
                try:
                    self.follow()
                except Exception:  # a replica that does not poll retries next round
                    logger.exception("following the store failed")
            self.wake.wait(self.interval)
            self.wake.clear()

    def round(self) -> None:
        """One poll round; its error, if any, is kept until a round succeeds."""
        try:
            self.poll_round()
        except Exception as exc:  # never let the poller die (logged below)
            text = f"{type(exc).__name__}: {exc}"
            if self.errors.get("loop") != text:  # once per new error, not every 0.2 s
                logger.exception("a poll round of the control plane failed: %s", text)
            self.errors["loop"] = text
        else:
            if self.errors.pop("loop", None) is not None:
                logger.info("the control plane's poll rounds succeed again")
