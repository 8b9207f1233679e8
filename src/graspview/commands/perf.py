"""``graspview perf``: time the geometry core, the simulator and one episode on this machine and
print the medians (the figures themselves are measured in :mod:`graspview.perf`)."""

from __future__ import annotations

import json

from graspview.perf import format_perf_table, run_model_perf, run_perf, run_sim_perf


def perf_command(
    *,
    as_json: bool = False,
    quick: bool = False,
    repeats: int = 7,
    sim: bool = True,
    models: bool = True,
) -> int:
    """CLI body of ``graspview perf``: print the table (or JSON) and return the exit code 0."""
    results = run_perf(quick=quick, repeats=repeats)
    if sim:
        results.update(run_sim_perf(quick=quick, repeats=repeats))
    if models:
        results.update(run_model_perf(quick=quick, repeats=repeats))
    print(json.dumps(results, indent=2) if as_json else format_perf_table(results, quick=quick))
    return 0
