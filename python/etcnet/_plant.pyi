import os
from typing import Any, Optional, Protocol, Sequence, Union

from etcnet._etcnet import ScenarioLike

class Plant(Protocol):
    def output(self) -> float: ...
    def step(self, k: int, u: float) -> None: ...

def serve_plant(
    plant: Plant,
    scenario: ScenarioLike,
    *,
    run_id: str,
    transport: str = "iceoryx2",
    out: Optional[Union[str, "os.PathLike[str]"]] = None,
    clock: str = "lockstep",
    period_ms: Optional[float] = None,
    peer_timeout_ms: Optional[int] = None,
    connect_timeout_ms: Optional[int] = None,
    listen: Optional[Union[str, Sequence[str]]] = None,
    connect: Union[str, Sequence[str]] = (),
) -> dict[str, Any]:
    """Joins run ``run_id`` as its plant node, stepping ``plant``; returns the node's report."""
