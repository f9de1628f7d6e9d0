"""Shifting a running traffic light's program so that one of its links turns green at a chosen time.

A scene that tests a junction wants the ego to meet the light at a known moment (its red ending as it
arrives, the crossing stream's amber beginning), not wherever the program's cycle happens to be; the
program itself (phases, durations) is kept, only where the light is in it moves.
"""
from __future__ import annotations

from networks.errors import UserError
from networks.signals import GREEN, signal_codes


def green_in(api, tls: str, link: int, seconds: float) -> None:
    """Put light `tls` in the phase (and the time left in it) from which its running program turns link
    `link` green `seconds` from now."""
    tl = api.trafficlight
    program = tl.getProgram(tls)
    logic = next((lg for lg in tl.getAllProgramLogics(tls) if lg.programID == program), None)
    if logic is None or not logic.phases:
        raise UserError(f"traffic light {tls} runs no program whose phases could be shifted")
    phases = logic.phases
    green = [len(p.state) > link and signal_codes(p.state[link])[0] == GREEN for p in phases]
    onsets = [i for i in range(len(phases)) if green[i] and not green[i - 1]]
    if not onsets:
        raise UserError(f"traffic light {tls} never turns link {link} green from another state")
    # a phase's end shows one simulation step after its remaining time runs out
    i, left = onsets[0], float(seconds) - api.simulation.getDeltaT()
    cycle = sum(p.duration for p in phases)
    left = left % cycle if cycle > 0 and left > 0.0 else 0.0
    if left <= 0.0:
        tl.setPhase(tls, i)
        return
    while True:  # walk back from the green's onset through the phases before it
        i = (i - 1) % len(phases)
        if left <= phases[i].duration:
            break
        left -= phases[i].duration
    tl.setPhase(tls, i)
    tl.setPhaseDuration(tls, left)
