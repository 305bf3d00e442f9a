"""What plant_sim's log says about a run, for the graph tests (test/ is on pytest's path)."""
from __future__ import annotations

import re
from pathlib import Path

from rfgun_ros import topics

_RESENT = re.compile(r"\(t = ([0-9.]+) s\): still waiting .*; re-sending")


def resent_ticks(run_dir: Path) -> set[int]:
    """Stamps (ns) of the ticks plant_sim re-sent (no answer within answer_timeout_s: on a loaded
    host a first sample can wait for a DDS repair), from the warnings in ``run_dir/plant_sim.log``."""
    text = (Path(run_dir) / "plant_sim.log").read_text(errors="replace")
    return {topics.seconds_to_ns(float(t)) for t in _RESENT.findall(text)}


def resend_count(run_dir: Path) -> int:
    """How many times plant_sim re-sent a tick (each re-send publishes the tick's messages again)."""
    return len(_RESENT.findall((Path(run_dir) / "plant_sim.log").read_text(errors="replace")))


def drop_resent_repeats(stamps: list[int], resent: set[int]) -> list[int]:
    """``stamps`` (ns, in arrival order) with the second copy of a re-sent tick removed: a tick the
    plant re-sent is published twice, back to back; any other repeat is kept (and fails a check
    that every tick arrives once)."""
    out: list[int] = []
    for s in stamps:
        if out and out[-1] == s and s in resent:
            continue
        out.append(s)
    return out
