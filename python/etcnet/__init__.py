"""etcnet from Python: the event-triggered output-feedback optimal tracking scheme of Wang &
Wang (IJNDI 2024), its scenarios, simulator, sweeps, fleets and recordings, and a plant written
in Python that the project's observer and controller nodes control.

Everything here calls the project's own Rust libraries (the extension ``etcnet._etcnet``) or,
for the processes, the project's own ``etcnet`` binary: the numbers are the CLI's, to the bit.
See docs/PYTHON.md.
"""

from etcnet._cli import RunError, run
from etcnet._plant import serve_plant
from etcnet._etcnet import (
    Scenario,
    ScenarioError,
    TRANSPORTS,
    SimResult,
    __version__,
    fleet,
    read_recording,
    read_report,
    read_trace,
    replay,
    scenario,
    scenarios,
    sim,
    sweep,
)

__all__ = [
    "RunError",
    "Scenario",
    "ScenarioError",
    "SimResult",
    "TRANSPORTS",
    "__version__",
    "fleet",
    "read_recording",
    "read_report",
    "read_trace",
    "replay",
    "run",
    "scenario",
    "scenarios",
    "serve_plant",
    "sim",
    "sweep",
]
