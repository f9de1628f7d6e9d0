"""Non-reactive background: every background vehicle replays a recorded nominal run of the same scene.

The recording is the scene's nominal rollout (scenarios.rollout: SUMO driving the whole scene, the ego
included), so it depends on the scene only, never on the planner under test. During the replay SUMO's own control of
those vehicles is off and each is placed at its recorded pose every step: they ignore the ego and the
adversary, as nuPlan's non-reactive agents do. Vehicles the recording never saw (inserted later in
this run) stay under SUMO's control.
"""
from __future__ import annotations

import numpy as np

from sumo_bridge.external import Pose, detach, place
from sumo_bridge.history import AgentHistory
from sumo_bridge.runlog import ROLE_BACKGROUND, RunLog
from sumo_bridge.states import VehicleStates


class ReplayedBackground:
    """An Agent (sumo_bridge.engine) that places every recorded background vehicle at its recorded pose."""

    vehicle_id = None  # drives no single vehicle of its own

    def __init__(self, session, recording: RunLog, skip=lambda vid: False):
        self.api, self.log, self.skip = session.api, recording, skip
        self.events: list[dict] = []
        bg = np.flatnonzero(recording.role == ROLE_BACKGROUND)
        self.column = {str(recording.agent_ids[i]): int(i) for i in bg}
        self._detached: set[str] = set()

    def overwrite(self, states: VehicleStates) -> None:
        pass  # SUMO's echo of a replayed pose is the recorded pose

    def act(self, k: int, states: VehicleStates, history: AgentHistory) -> None:
        nxt = k + 1  # the pose each vehicle must hold after this SUMO step
        if nxt >= self.log.num_steps:
            return
        L = self.log
        for vid in states.ids:
            i = self.column.get(vid)
            if i is None or self.skip(vid) or not np.isfinite(L.x[nxt, i]):
                continue
            if vid not in self._detached:
                detach(self.api, vid)
                self._detached.add(vid)
            place(self.api, vid, Pose(float(L.x[nxt, i]), float(L.y[nxt, i]), float(L.heading[nxt, i]),
                                       float(L.speed[nxt, i]), float(L.accel[nxt, i])), float(L.length[i]))

    def extras(self, steps: int) -> dict[str, np.ndarray]:
        return {}
