"""etcnet from Python: the event-triggered output-feedback optimal tracking scheme of Wang &
Wang (IJNDI 2024), its scenarios, simulator, sweeps, fleets and recordings, and a plant written
in Python that the project's observer and controller nodes control.

Everything here calls the project's own Rust libraries (the extension ``etcnet._etcnet``): the
numbers are the CLI's, to the bit. See docs/PYTHON.md.
"""

from etcnet._etcnet import (
    Scenario,
    ScenarioError,
    SimResult,
    __version__,
    scenario,
    scenarios,
    sim,
)

__all__ = [
    "Scenario",
    "ScenarioError",
    "SimResult",
    "__version__",
    "scenario",
    "scenarios",
    "sim",
]
