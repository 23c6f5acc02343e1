"""When a frame arrived, by the client's own clock (docs/live.md, "Arrival times").

The server's scheduler batches clients in step by their arrival times. A frame that arrives while a batch
runs on the event loop is read only when the batch ends, so its read time lags its arrival by up to a
batch. Each frame also carries its client's timestamp. The offset (read time - timestamp) is the link's
delay plus however long the frame waited to be read. Its smallest value over the last second is the
link's own, so the timestamp plus that offset is an arrival time the loop's delays cannot move, and it
is never later than the read time. The server uses it with ``jlm-env serve --arrival client``; by default
it takes read times (docs/live.md says why).
"""

from __future__ import annotations

import math
import re
from collections import deque
from dataclasses import dataclass, field

# a frame's "time" (protocol.frame_message writes it near the start); a scheduling hint, read without
# parsing the message: a message it misreads is parsed, and its errors reported, by the batch as before
_TIME = r'"time"\s*:\s*(-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?)'
_TIME_STR, _TIME_BYTES = re.compile(_TIME), re.compile(_TIME.encode())


def client_time(text: str | bytes) -> float | None:
    """A message's ``time`` field (the client's clock, s) if it has a finite number there, else None."""
    match = (_TIME_STR if isinstance(text, str) else _TIME_BYTES).search(text)
    if match is None:
        return None
    value = float(match.group(1))
    return value if math.isfinite(value) else None


@dataclass
class ArrivalClock:
    """One client's clock mapped to the server's: :meth:`arrival` takes a message's read time and client
    time and gives its arrival time. ``window``: seconds of recent offsets whose smallest is the link's
    own delay (long enough to hold an unhurried read, short enough to follow the clocks' drift).
    ``max_delay``: an offset this far above the smallest means the client's clock jumped back (or a read
    waited this long), and the mapping starts again from this frame."""

    window: float = 1.0
    max_delay: float = 0.03
    _offsets: deque[tuple[float, float]] = field(default_factory=deque, repr=False)  # (read, offset)

    def arrival(self, read: float, sent: float | None) -> float:
        """The arrival time (the server's clock) of a message read at ``read`` and stamped ``sent`` by its
        client (None: no stamp, and the read time stands)."""
        if sent is None:
            return read
        offset, q = read - sent, self._offsets
        while q and q[0][0] < read - self.window:  # too old
            q.popleft()
        while q and q[-1][1] >= offset:  # a later, smaller offset: those can no longer be the smallest
            q.pop()
        q.append((read, offset))
        if offset - q[0][1] > self.max_delay:  # the client's clock jumped back: start from this frame
            q.clear()
            q.append((read, offset))
        return sent + q[0][1]

    def reset(self) -> None:
        self._offsets.clear()
