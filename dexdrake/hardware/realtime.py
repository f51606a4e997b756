"""Real-time pacing done in Python, so that background threads (the Modbus link or server) keep running.

Drake's own pacing (``Simulator.set_target_realtime_rate``) sleeps inside ``AdvanceTo`` while holding
Python's GIL, which starves the Modbus threads of the same process for whole chunks. `RealTimeClock`
advances the simulator in short steps and sleeps between them with ``time.sleep``, which lets the
other threads run. Behind real time it runs the steps back to back until it has caught up.
"""

from __future__ import annotations

import time


class RealTimeClock:
    """Advances ``simulator`` so that its time tracks the wall clock since `reset`."""

    def __init__(self, simulator, *, step: float = 0.005):
        self._simulator = simulator
        self._step = float(step)
        self.reset()

    def reset(self) -> None:
        """From now on, simulated time advances one second per wall-clock second."""
        self._wall_start = time.monotonic()
        self._sim_start = self._simulator.get_context().get_time()

    def advance_to(self, end_time: float, should_stop=None) -> None:
        """Advances to ``end_time`` (s, simulated) in steps, sleeping whenever ahead of the wall clock;
        stops early when ``should_stop()`` returns True (checked after every step)."""
        context = self._simulator.get_context()
        while context.get_time() < end_time:
            self._simulator.AdvanceTo(min(context.get_time() + self._step, end_time))
            ahead = (context.get_time() - self._sim_start) - (time.monotonic() - self._wall_start)
            if ahead > 0:
                time.sleep(ahead)
            if should_stop is not None and should_stop():
                return
