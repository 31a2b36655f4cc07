"""Another node's cycle samples, read into the frames this node takes (runtime.zenoh_bus's receiving side).

An :class:`Incoming` is one sending node's cycle key as a receiver sees it: what its samples may
hold, which of their frames the receiver takes, and its own counts of the samples it refused
(``bad_samples``) and the gaps in its counter (``lost_samples``). One thread reads one sender's
samples at a time (the bus's reader, or that sender's subscriber callback), so the counts need
no lock.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import can
import zenoh

from protocol.database import e2e_data_id
from protocol.zenoh_sample import MAX_SAMPLE_LENGTH, SampleError, decode_cycle, key_crc
from runtime import _cycle_sample
from runtime.inproc_bus import DataFrame, data_frame
from runtime.zenoh_channel import sent_time


class Incoming:
    """The sender's cycle key: what its samples may hold (``sends``), which of it this node
    takes (``takes``: frame ID -> extended), the E2E-protected ones among those; the channel
    its samples wait in (``handler``; None when a callback takes them) with when the reader
    last emptied it (``looked_at``, time.time() s)."""

    __slots__ = ("key", "prefix", "sends", "sends_ids", "takes", "takes_ids", "protected", "last_seq", "handler",
                 "looked_at", "bad_samples", "lost_samples")

    def __init__(self, key: str, sends: list, takes: list, now: float):
        """``sends``, ``takes``: DBC messages; ``now``: time.time() at the subscription."""
        self.key, self.prefix = key, key_crc(key)
        self.sends = frozenset(m.frame_id for m in sends)
        self.sends_ids = _ids(self.sends)  # for the compiled reader
        self.takes = {m.frame_id: m.is_extended_frame for m in takes}
        # The compiled reader builds 11-bit frames only: with a 29-bit one among them, Python does.
        self.takes_ids = None if any(self.takes.values()) else _ids(self.takes)
        self.protected = tuple((m.frame_id, m.is_extended_frame) for m in takes if e2e_data_id(m) is not None)
        self.last_seq: int | None = None
        self.handler = None
        # A sample found in the channel without a stamp arrived since (its stamp then: the
        # earliest it can have come).
        self.looked_at = now
        self.bad_samples = 0  # refused by their own check (protocol.zenoh_sample)
        self.lost_samples = 0  # gaps in the sender's 32-bit counter

    def frames(self, sample: zenoh.Sample, unstamped: float, now: float) -> Sequence[can.Message]:
        """The frames of ``sample`` this node takes, stamped when it was put
        (zenoh_channel.sent_time), or ``unstamped`` (time.time() s, the earliest it can have
        come) for a sample without a stamp or with one later than ``now`` (time.time() s, taken
        when the reader looked for it: a clock ahead of this host's stamped it, or it came during
        the look, and its age cannot be told); for a
        sample that fails its own check (counted in ``bad_samples``), a frame with no data per
        E2E-protected message; none for a delete (a wake-up, zenoh_channel.WakeTimer: a delete
        carries no data, whoever sends it)."""
        payload = sample.payload
        size = len(payload)
        if not size and sample.kind == zenoh.SampleKind.DELETE:
            return ()
        stamp = sent_time(sample)
        if stamp is None or stamp > now:
            stamp = unstamped
        try:
            if size > MAX_SAMPLE_LENGTH:  # refused before it is copied out of Zenoh
                raise SampleError(self.key, "size", f"sample of {size} bytes, at most {MAX_SAMPLE_LENGTH}")
            seq, frames = self.decode(payload.to_bytes(), stamp)
        except SampleError:
            self.bad_samples += 1
            return [_frame(frame_id, extended, b"", stamp) for frame_id, extended in self.protected]
        if self.last_seq is not None:
            gap = (seq - self.last_seq) & 0xFFFFFFFF
            if 1 < gap < 0x80000000:
                self.lost_samples += gap - 1
        self.last_seq = seq
        return frames

    def decode(self, payload: bytes, stamp: float) -> tuple[int, Sequence[can.Message]]:
        """The sample's counter and the frames of it this node takes (not a message it sends
        too), each stamped ``stamp`` (time.time(), s), read in C (protocol.zenoh_sample.decode_cycle);
        or the reference's SampleError naming the field, for a sample the compiled reader refuses."""
        if self.takes_ids is not None:
            decoded = _cycle_sample.frames(payload, self.sends_ids, self.prefix, self.takes_ids, DataFrame, stamp)
        else:
            decoded = _cycle_sample.decode(payload, self.sends_ids, self.prefix)
            if decoded is not None:
                takes = self.takes
                decoded = decoded[0], [_frame(i, takes[i], data, stamp) for i, data in decoded[1] if i in takes]
        if decoded is None:
            decode_cycle(self.key, payload, self.sends, self.prefix)  # raises the SampleError that says why
            raise SampleError(self.key, "sample", "refused by the compiled reader though the reference accepts it")
        return decoded


def _frame(frame_id: int, extended: bool, data: bytes, stamp: float) -> can.Message:
    """A received frame; an 11-bit one as the in-process bus builds it (read-only, a quarter of
    can.Message's cost, for every frame of every sample)."""
    if extended:
        return can.Message(arbitration_id=frame_id, data=data, is_extended_id=True, timestamp=stamp)
    return data_frame(frame_id, data, stamp)


def _ids(frame_ids) -> bytes:
    """Frame IDs as the compiled reader takes them: sorted native uint32."""
    return struct.pack(f"={len(frame_ids)}I", *sorted(frame_ids))
