"""Type stubs of etcnet's Rust extension (re-exported by ``etcnet``)."""

import os
from typing import Any, Mapping, Optional, Union

import numpy as np
import numpy.typing as npt

__version__: str
#: The transports a served plant can use in this build: ("iceoryx2",), and "zenoh" in a build
#: with the cargo feature `zenoh` (MATURIN_PEP517_ARGS="--features zenoh" pip install ./python).
TRANSPORTS: tuple[str, ...]

OverrideValue = Union[bool, int, float, str, None, list, dict]
ScenarioLike = Union["Scenario", str, "os.PathLike[str]"]

class ScenarioError(ValueError):
    """A scenario that cannot be loaded or is not valid; the message names the key or file."""

    key: Optional[str]
    """The dotted key the error is about, or None (a file that cannot be read, an unknown name)."""

class Scenario:
    """A resolved, validated scenario (``etcnet.scenario``)."""

    @property
    def name(self) -> str: ...
    @property
    def n(self) -> int:
        """The plant's order."""
    @property
    def steps(self) -> int:
        """K, the number of steps."""
    def to_dict(self) -> dict[str, Any]:
        """The resolved scenario as nested dicts, every default written out."""
    def toml(self) -> str:
        """The resolved scenario as TOML text; loads back to the same scenario."""
    def replace(self, overrides: Mapping[str, OverrideValue]) -> "Scenario":
        """A copy with ``overrides`` applied."""

class SimResult:
    """One run's figures as ``etcnet sim --summary`` writes them, and its trace."""

    scenario: str
    pattern: str
    steps: int
    events: int
    trigger_rate: float
    savings: float
    mste: float
    half_mste: float
    diverged: Optional[str]
    warning: Optional[str]
    links: list[dict[str, Any]]
    baseline: Optional["SimResult"]
    trace: Optional[dict[str, npt.NDArray[Any]]]
    """Column name (``k``, ``y``, ``yd``, ``z1``, ``x1``.., ``xhat1``.., ``u``, ``J``, ``event``,
    ``theta1``.., ``wc``, ``wa``) to a numpy array: uint64 for ``k``, bool for ``event``, float64
    for the rest."""

def scenario(
    name_or_path: Union[str, "os.PathLike[str]"], overrides: Optional[Mapping[str, OverrideValue]] = None
) -> Scenario:
    """A shipped scenario by name or a TOML file, with ``--set``-style overrides."""

def scenarios() -> list[str]:
    """The shipped scenarios' names."""

def sim(
    scenario: ScenarioLike, pattern: str = "networked", baseline: bool = True, trace: bool = True
) -> SimResult:
    """The scheme in this process, as ``etcnet sim --pattern PATTERN``; GIL released, Ctrl-C stops it."""

def sweep(
    scenario: str,
    grid: Mapping[str, list[OverrideValue]],
    *,
    overrides: Optional[Mapping[str, OverrideValue]] = None,
    pattern: str = "centralized",
) -> dict[str, Any]:
    """``etcnet sweep``: sweep.csv's columns (grid keys as lists of str, figures as numpy arrays)."""

def fleet(
    scenario: str = "paper_watch",
    loops: int = 1,
    *,
    overrides: Optional[Mapping[str, OverrideValue]] = None,
    vary: Optional[list[str]] = None,
    seed: int = 0,
) -> dict[str, Any]:
    """``etcnet fleet --summary``'s JSON, ``per_loop`` as columns of numpy arrays."""

def read_recording(path: Union[str, "os.PathLike[str]"]) -> dict[str, Any]:
    """A recording (MCAP) as ``{"run": {...}, "topics": {topic: {field: array}}}``."""

def replay(
    path: Union[str, "os.PathLike[str]"], node: str, overrides: Optional[Mapping[str, OverrideValue]] = None
) -> dict[str, Any]:
    """``etcnet replay``: ``identical``, ``first_difference``, ``divergence``, counts."""

def read_report(path: Union[str, "os.PathLike[str]"]) -> dict[str, Any]:
    """A node's ``<node>.report`` (``--out DIR``) as a dict."""

def read_trace(path: Union[str, "os.PathLike[str]"]) -> dict[str, npt.NDArray[Any]]:
    """A trace CSV as the columns of ``SimResult.trace``."""

def serve_plant(
    plant: Any,
    scenario: str,
    *,
    run_id: str,
    transport: str,
    out: Optional[str],
    clock: str,
    period_ms: Optional[float],
    peer_timeout_ms: Optional[int],
    connect_timeout_ms: Optional[int],
    listen: list[str],
    connect: list[str],
) -> dict[str, Any]:
    """The Rust side of ``etcnet.serve_plant`` (``etcnet/_plant.py``)."""
