"""How long a radar frame waited in the receive buffer before the frame path read it.

A frame that waited is old news: evasive setpoints driven by frames that had sat in
a full serial buffer went on 1.1 s into a radar silence. The frame path
sees when it *read* a frame's bytes, not when they reached the kernel's buffer, so
:class:`FrameWait` gives a lower bound of the wait from two facts:

1. **The wire.** Bytes that followed the frame in the same read crossed the UART
   after its last byte, at 10 bits a byte (8N1). ``arrival_ns`` passed in is that
   estimate already (:meth:`doa_daemon.core.Core.feed`): the read's time minus the
   wire time of the bytes behind the frame, so the wait is at least
   ``read_ns - arrival_ns``.
2. **The radar's frame clock.** The radar sends a frame every frame period and
   numbers them. After a read that emptied the buffer (it returned less than a full
   read: more would have come otherwise), the last frame A of that read had begun
   to arrive by ``s_A = a_A - L_A 10 / baud`` (its arrival estimate less its own
   wire time). Frame k, numbered n_k after n_A, was sent (n_k - n_A) periods after
   A and had therefore arrived in full by

       latest_k = s_A + (n_k - n_A) T' + L_k 10 / baud + j,

   with L_k its length, j = ``radar.output_jitter_s`` (the radar's processing time
   varies, the USB bridge batches bytes) and T' a period no shorter than the
   radar's: the larger of ``radar.frame_period_s`` and the shortest spacing
   measured between the last 8 such anchors, 0.1 % longer for the radar's clock.
   (The measurement guards against a ``frame_period_s`` shorter than the radar's:
   a spacing falls short of the period by the anchors' jitter at most, so such a
   radar's frames are then said to have waited at most j too long per frame
   between anchors, that is only while the frame path is behind.)
   So the wait of a frame read at ``read_ns`` is at least ``read_ns - latest_k``.
   This is what sees a backlog: a frame path that is behind reads full reads, one
   after the other, each holding a frame or two, and the frames in them can be
   seconds old (the first bound sees only the bytes of one read).

Both bounds hold whatever the kernel's buffer held, so the estimate never says a
frame waited when it did not, with one proviso: bound 2 assumes the radar sent
every frame in between (a radar paused without restarting its frame counter makes
the first frame after the pause look old: that one frame may not start a
manoeuvre; the next read re-anchors). A new numbering (the radar restarted: frame
numbers go back, or jump by more than ``_MAX_FRAMES_AHEAD``) and a frame number
that repeats (sub-frames) give no bound 2. The estimator reads no clock: times
come in, so a recording's replay reproduces every estimate.
"""

from __future__ import annotations

from doa_daemon.config import RadarConfig

__all__ = ["FrameWait"]

#: a frame numbered further than this after the anchor belongs to a new numbering
_MAX_FRAMES_AHEAD = 100_000
#: anchors further apart than this many frames do not measure the period
_MAX_SPACING_FRAMES = 100
#: the measured period is the shortest of this many anchor spacings
_SPACINGS = 8
#: T' exceeds the period by this fraction (crystal tolerance, both clocks)
_PERIOD_MARGIN = 1e-3


class FrameWait:
    """Lower bound of each frame's wait in the receive buffer (module docstring).

    Per read: :meth:`frame` for each frame it completed, in order, then
    :meth:`read_done` with the read's size.
    """

    def __init__(self, radar: RadarConfig, read_size: int) -> None:
        self.read_size = int(read_size)
        self._wire_ns_per_byte_x1000 = 10 * 10**12 // radar.data_baud
        self._period_cfg_ns = int(round(radar.frame_period_s * 1e9))
        self._jitter_ns = int(round(radar.output_jitter_s * 1e9))
        self._spacings_ns = [0] * _SPACINGS   # 0: none yet
        self._next_spacing = 0
        self.period_ns = self._margin(self._period_cfg_ns)
        self._anchor_number = -1
        self._anchor_ns = 0         # s_A: when the anchor frame began to arrive, at the latest
        self._last_number = -1      # the last frame of the read in progress
        self._last_ns = 0

    @staticmethod
    def _margin(period_ns: int) -> int:
        return period_ns + int(period_ns * _PERIOD_MARGIN)

    def frame(self, frame_number: int, total_len: int, arrival_ns: int, read_ns: int) -> int:
        """The least time [ns] the frame waited: read at ``read_ns``, last byte in by
        ``arrival_ns`` (the wire estimate, bound 1)."""
        wait = read_ns - arrival_ns
        if self._anchor_number >= 0:
            ahead = (frame_number - self._anchor_number) & 0xFFFFFFFF
            if 1 <= ahead <= _MAX_FRAMES_AHEAD:
                latest = (self._anchor_ns + ahead * self.period_ns
                          + total_len * self._wire_ns_per_byte_x1000 // 1000
                          + self._jitter_ns)
                wait = max(wait, read_ns - latest)
        self._last_number = frame_number
        self._last_ns = arrival_ns - total_len * self._wire_ns_per_byte_x1000 // 1000
        return max(wait, 0)

    def read_done(self, n_bytes: int) -> None:
        """The read of ``n_bytes`` is done: if it emptied the buffer (shorter than a
        full read), its last frame becomes the anchor of bound 2."""
        number, arrival = self._last_number, self._last_ns
        self._last_number = -1
        if n_bytes >= self.read_size or number < 0:
            return
        if self._anchor_number >= 0:
            ahead = (number - self._anchor_number) & 0xFFFFFFFF
            if 1 <= ahead <= _MAX_SPACING_FRAMES and arrival > self._anchor_ns:
                self._spacings_ns[self._next_spacing] = (arrival - self._anchor_ns) // ahead
                self._next_spacing = (self._next_spacing + 1) % _SPACINGS
                measured = self._period_cfg_ns * 1000        # the shortest spacing
                for spacing in self._spacings_ns:
                    if 0 < spacing < measured:
                        measured = spacing
                self.period_ns = self._margin(max(self._period_cfg_ns, measured))
        self._anchor_number, self._anchor_ns = number, arrival
