"""What zenoh-python's channels do not give a reader: a timed receive, and when a sample was sent.

A subscriber's ring channel (``zenoh.handlers.RingChannel``) holds what arrives until the reading
thread takes it, with no Python on Zenoh's threads; but its ``recv`` has no timeout in Python,
and a sample taken from it does not say when it came, which the runtime's frame-age check needs
(runtime.can_io: a stalled runtime's backlog is not fresh).

- **When.** :func:`sent_time`: a sample's Zenoh timestamp, which a session with timestamping on
  (every session runtime.zenoh_link configures) gives everything it puts, and what reaches it
  without one: its clock when it put it, or when the unstamped sample arrived. That clock is a
  hybrid logical clock (NTP64 from the Unix epoch): the host's time, or ahead of it, never
  behind, since it takes on the latest stamp any peer sent it (within Zenoh's tolerance, 500 ms
  by default) and never goes back, also when the host's clock steps back. So a stamp can lead
  the receiver's ``time.time()``; the receiver (runtime.zenoh_incoming) does not trust one that
  does, and an age judged from a stamp is short by the stamping clock's lead. Across hosts
  their clocks must agree, as they must for the CAN commands' freshness values (protocol.secoc).
  Zenoh's per-sample receive stamp (timestamp instrumentation) would say when it arrived, but
  costs 25-40 us a round trip on this machine's plant I/O (BENCHMARKS.md, "Zenoh I/O round
  trip").
- **Deadline.** :class:`WakeTimer` ends a reader's blocking ``recv`` at its deadline by putting a
  *delete* on the channel's key for its own session only: the channel hands it to the reader like
  any sample, and a reader takes a delete as no data.
"""

from __future__ import annotations

import logging
import math
import threading
import time

import zenoh


def sent_time(sample: zenoh.Sample) -> float | None:
    """When ``sample`` was put (its Zenoh timestamp, as time.time() seconds: the sending
    session's, or that of the first session on its way that stamps, this one's included, when
    it arrived), or None if no session on its way stamps."""
    stamp = sample.timestamp
    return None if stamp is None else stamp.get_time_as_ntp64().as_secs_f64()


class WakeTimer:
    """Ends a reader's wait on a Zenoh channel at its deadline: this thread puts a delete on the
    channel's key, for this session only, which the channel hands to the waiting reader.

    Deadlines move forward wait after wait, so the thread is woken only when a wait asks for an
    earlier one than it sleeps towards (or it sleeps towards none): a reader that waits every
    cycle costs it a wake-up per expired deadline, not per wait. If the delete ever fails, or
    anything else stops the thread, ``running`` goes False (logged once) and readers must not
    block on it any more."""

    def __init__(self, session: zenoh.Session):
        self._session = session
        self._changed = threading.Condition()
        self._key: str | None = None  # the key of the channel waited on; None: no wait
        self._deadline = math.inf  # time.monotonic() at which that wait ends
        self._sleeps_until = math.inf  # what the thread waits for now
        self._closed = False
        self.running = True
        self._thread = threading.Thread(target=self._run, name="zenoh-channel-wake", daemon=True)
        self._thread.start()

    def arm(self, key: str, deadline: float) -> None:
        """A wait on ``key``'s channel begins; it ends at ``deadline`` (time.monotonic(), s)."""
        with self._changed:
            self._key, self._deadline = key, deadline
            if deadline < self._sleeps_until:
                self._changed.notify()

    def disarm(self) -> None:
        """The wait ended (a sample came). Without the lock: it runs right after every wake-up,
        and a deadline the thread judges meanwhile costs a stale delete, which the next wait
        takes as no data and waits on."""
        self._key = None

    def close(self) -> None:
        with self._changed:
            self._closed = True
            self._changed.notify()
        self._thread.join(1.0)

    def _run(self) -> None:
        try:
            with self._changed:
                while not self._closed:
                    key = self._key
                    left = self._deadline - time.monotonic() if key is not None else math.inf
                    if left > 0:
                        # The deadline itself, not the clock plus what is left: a later wait for the
                        # same deadline (a reader's next recv in one read) is then no earlier.
                        self._sleeps_until = self._deadline if key is not None else math.inf
                        # Sleep in pieces Condition.wait takes (it refuses more than TIMEOUT_MAX).
                        self._changed.wait(None if left == math.inf else min(left, threading.TIMEOUT_MAX))
                        continue
                    self._key, self._sleeps_until = None, math.inf
                    self._session.delete(key, allowed_destination=zenoh.Locality.SESSION_LOCAL)
        except Exception:  # the session closed, or worse: no wait can be ended any more
            if not self._closed:
                logging.getLogger(__name__).exception("waits on Zenoh channels can no longer be ended")
        finally:
            self.running = False
