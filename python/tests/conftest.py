"""Shared fixtures: the repository, the `corrdepth` command line beside the
package (the same build's binary), and scenes it renders."""

import os
import subprocess
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def repository() -> Path:
    return REPOSITORY


@pytest.fixture(scope="session")
def cli() -> Path:
    """The command line: $CORRDEPTH_BIN, else target/release/corrdepth."""
    path = Path(os.environ.get("CORRDEPTH_BIN", REPOSITORY / "target/release/corrdepth"))
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} is missing: build it with `cargo build --release -p corrdepth-host` "
            "or set CORRDEPTH_BIN"
        )
    return path


def run(cli: Path, *args: str) -> str:
    """Runs the command line; its stdout, or a failure with its stderr."""
    done = subprocess.run([str(cli), *args], capture_output=True, text=True)
    assert done.returncode == 0, f"corrdepth {' '.join(args)} failed:\n{done.stderr}"
    return done.stdout


@pytest.fixture(scope="session")
def synthetic_scenes(cli, tmp_path_factory) -> Path:
    """Three synthetic scenes at the networks' size (seeds 910..912)."""
    root = tmp_path_factory.mktemp("scenes")
    run(cli, "synth", "--out", str(root), "--count", "3", "--seed", "910", "--sources", "2")
    return root
