"""What the tests share: the `etcnet` binary they compare the bindings with, and unique run ids."""

import os
import pathlib
import shutil
import subprocess
import uuid

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]


def etcnet_binary():
    """The CLI: $ETCNET_BIN, else the workspace's debug build, else `etcnet` on PATH."""
    given = os.environ.get("ETCNET_BIN")
    if given:
        return pathlib.Path(given)
    built = REPO / "target" / "debug" / "etcnet"
    if built.exists():
        return built
    found = shutil.which("etcnet")
    return pathlib.Path(found) if found else None


@pytest.fixture(scope="session")
def etcnet_bin():
    path = etcnet_binary()
    if path is None or not path.exists():
        message = "no etcnet binary: build it (cargo build) or set ETCNET_BIN"
        if os.environ.get("CI") == "true":
            pytest.fail(message)
        pytest.skip(message)
    return path


@pytest.fixture
def cli(etcnet_bin):
    """Runs `etcnet ARGS...`, returning the completed process (stdout and stderr as text)."""

    def run(*args, check=True, timeout=600):
        p = subprocess.run(
            [str(etcnet_bin), *map(str, args)], capture_output=True, text=True, timeout=timeout
        )
        if check and p.returncode != 0:
            raise AssertionError(f"etcnet {' '.join(map(str, args))} exited {p.returncode}:\n{p.stderr}")
        return p

    return run


@pytest.fixture
def run_id():
    """A run id no other test (of this or another session on the machine) uses."""
    return f"py{os.getpid()}-{uuid.uuid4().hex[:8]}"
