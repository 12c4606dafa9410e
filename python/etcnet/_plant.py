"""``etcnet.serve_plant``: a plant written in Python as the plant node of a run."""

import os
import tempfile

from etcnet import _etcnet


def serve_plant(
    plant,
    scenario,
    *,
    run_id,
    transport="iceoryx2",
    out=None,
    clock="lockstep",
    period_ms=None,
    peer_timeout_ms=None,
    connect_timeout_ms=None,
    listen=None,
    connect=(),
):
    """Joins run ``run_id`` as its plant node, stepping ``plant``: any object with
    ``output() -> float`` (the current ``y``) and ``step(k, u)`` (apply ``u(k)``, advance to
    ``k + 1``), and optionally ``state() -> sequence of n floats`` (``x(k)`` for the trace; without
    it the trace's ``x2..xn`` are 0). The observer and controller are the project's
    ``etcnet node observer|controller`` processes (by hand, or ``etcnet run --plant external``).

    The node is the project's own: its transport (iceoryx2, or Zenoh in a build with it), codec,
    counts, rows and report, written to ``out`` (``etcnet node --out DIR``) as the built-in plant
    node writes them. ``scenario`` (a Scenario, a shipped name or a path) must be the run's.
    Returns the node's report as a dict. A ``step`` or ``output`` that raises, or an ``output``
    that is not a finite float, ends the run: the exception is raised here (with a note naming
    the plant and the step), and the peers exit naming the plant. The GIL is released between
    callbacks; Ctrl-C stops the node (KeyboardInterrupt)."""
    if not isinstance(run_id, str):
        raise TypeError(f"run_id: expected a str, got {type(run_id).__name__}")
    if isinstance(connect, str):
        connect = [connect]
    common = dict(
        run_id=run_id,
        transport=transport,
        out=None if out is None else os.fspath(out),
        clock=clock,
        period_ms=period_ms,
        peer_timeout_ms=peer_timeout_ms,
        connect_timeout_ms=connect_timeout_ms,
        listen=[listen] if isinstance(listen, str) else list(listen or []),
        connect=list(connect),
    )
    if isinstance(scenario, _etcnet.Scenario):
        with tempfile.TemporaryDirectory(prefix="etcnet-plant-") as d:
            path = os.path.join(d, "scenario.toml")
            with open(path, "w") as f:
                f.write(scenario.toml())
            return _etcnet.serve_plant(plant, path, **common)
    if not isinstance(scenario, (str, os.PathLike)):
        raise TypeError(f"scenario: expected an etcnet.Scenario, a name or a path, got {type(scenario).__name__}")
    return _etcnet.serve_plant(plant, os.fspath(scenario), **common)
