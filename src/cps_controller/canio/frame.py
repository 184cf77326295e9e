"""``Frame``: a :class:`can.Message` that is cheap to deep-copy.

python-can's virtual bus deep-copies every frame once per receiving endpoint; the stock
``Message.__deepcopy__`` goes through :func:`copy.deepcopy` for the channel and the data and
costs ~4.5 us, the largest single cost of a lockstep cycle. A frame's fields are immutable
scalars except ``data``, so copying ``data`` as a new bytearray is a complete deep copy.
"""

from __future__ import annotations

from copy import deepcopy
from typing import Any

import can

_IMMUTABLE_CHANNELS = (str, int, type(None))


class Frame(can.Message):
    """A can.Message with a fast, complete ``__deepcopy__``; otherwise identical."""

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, Any] | None) -> Frame:
        channel = self.channel
        if not isinstance(channel, _IMMUTABLE_CHANNELS):
            channel = deepcopy(channel, memo)
        # Slot by slot, without Message.__init__'s conversions: the source is already a valid
        # frame, so its fields need no checking again (0.3 us instead of 1 us).
        new: Frame = object.__new__(Frame)
        new.timestamp = self.timestamp
        new.arbitration_id = self.arbitration_id
        new.is_extended_id = self.is_extended_id
        new.is_remote_frame = self.is_remote_frame
        new.is_error_frame = self.is_error_frame
        new.channel = channel
        new.dlc = self.dlc
        new.data = bytearray(self.data)
        new.is_fd = self.is_fd
        new.is_rx = self.is_rx
        new.bitrate_switch = self.bitrate_switch
        new.error_state_indicator = self.error_state_indicator
        return new
