import os
from typing import Any, Mapping, Optional, Sequence, Union

from etcnet._etcnet import OverrideValue, ScenarioLike

class RunError(RuntimeError):
    summary: Optional[dict[str, Any]]
    stderr: str

def binary(program: Optional[Union[str, "os.PathLike[str]"]] = None) -> "os.PathLike[str]": ...
def run(
    scenario: ScenarioLike = "paper_kmax",
    overrides: Optional[Mapping[str, OverrideValue]] = None,
    *,
    clock: str = "lockstep",
    period_ms: Optional[float] = None,
    transport: str = "iceoryx2",
    timeout_s: Optional[float] = None,
    baseline: bool = True,
    trace: bool = False,
    record: Optional[Union[str, "os.PathLike[str]"]] = None,
    args: Sequence[str] = (),
    program: Optional[Union[str, "os.PathLike[str]"]] = None,
) -> dict[str, Any]:
    """``etcnet run --summary``'s JSON as a dict (``trace=True``: the joined trace as arrays)."""
