"""Task objectives of the point-mass reacher, as autorl's `[env] objective = {function = ...}`
names them: functions of the episode (autorl.rl.objectives.Episode: its reset info, each step's
info and reward) returning a finite number, higher is better."""

from __future__ import annotations

from typing import Any


def final_closeness(episode: Any) -> float:
    """Minus the distance to the target when the episode ends (0 is on target)."""
    last = episode.infos[-1] if episode.infos else episode.reset_info
    return -float(last["distance"])
