"""The settings of the trajectory exports (``output.export``), apart from the writers in :mod:`.export` so that
reading run.yaml does not import them (a solve without exports never does)."""
from __future__ import annotations

from dataclasses import dataclass

from ..core.settings import setting


@dataclass(frozen=True)
class ExportSettings:
    """Which trajectory files to write (``outputs.export``)."""

    csv: bool = setting(True, doc="write <name>.csv with every sample and 1-sigma columns")
    gpx: bool = setting(True, doc="write <name>.gpx (GPX 1.1 track)")
    kml: bool = setting(True, doc="write <name>.kml (gx:Track, plus gate placemarks)")
    subtitles: bool = setting(True, doc="write <name>.srt and <name>.vtt: time, 3-D speed and split for a video "
                                        "of the run")
    rate_hz: float = setting(10.0, doc="GPX/KML point rate (decimated from the solution; 0 = every sample)",
                             unit="Hz", range=(0.0, None))
    height: str = setting("geoid", doc="GPX/KML heights: geoid = above the EGM2008 geoid (what map tools and "
                                       "watches call altitude), ellipsoidal = WGS-84 ellipsoidal",
                          choices=("geoid", "ellipsoidal"))
    geoid_separation_m: float | None = setting(None, doc="with height geoid: this geoid undulation N (a surveyed "
                                                         "local value) instead of the EGM2008 model", unit="m",
                                               range=(-120.0, 100.0))
    kml_linestring: bool = setting(False, doc="KML: also add a plain LineString (for tools without gx:Track)")
    subtitle_interval_s: float = setting(0.1, doc="time between subtitle cues", unit="s", range=(0.02, 10.0))
    video_offset_s: float = setting(0.0, doc="run time at the first frame of the video: a cue at run time t is "
                                             "shown at video time t − video_offset_s", unit="s")
