"""Reports of a run (paper Figs. 9, 11-13, 15, 17; Tables 3-4), model or live: ``metrics``
(numbers), ``figures`` (PNGs), ``markdown`` (report.md) and ``runs`` (the run folder: write it
whole, read it back, rebuild it from the vehicles' telemetry). Works from a :class:`gcs.model.RunResult`'s
arrays, so model runs and live runs recorded from telemetry share one report."""

from gcs.report.figures import figures
from gcs.report.markdown import live_markdown, markdown
from gcs.report.metrics import (
    desired_heading_rad,
    metrics,
    min_pair_distance_m,
    point_to_polyline_m,
    to_json,
    waypoint_errors_m,
)
from gcs.report.runs import (
    from_states,
    load_run,
    run_extras,
    save_mission,
    save_run,
    vehicle_time_at_start_s,
    write,
)

__all__ = [
    "desired_heading_rad",
    "figures",
    "from_states",
    "live_markdown",
    "load_run",
    "markdown",
    "metrics",
    "min_pair_distance_m",
    "point_to_polyline_m",
    "run_extras",
    "save_mission",
    "save_run",
    "to_json",
    "vehicle_time_at_start_s",
    "waypoint_errors_m",
    "write",
]
