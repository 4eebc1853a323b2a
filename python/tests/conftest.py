"""Shared helpers: where the `biped` binary is (the comparison with
`biped simulate` and the TensorBoard runs need it)."""

from __future__ import annotations

import os
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def biped_bin() -> pathlib.Path:
    """`$BIPED_BIN`, or the workspace's release build."""
    path = pathlib.Path(os.environ.get("BIPED_BIN", REPO / "target" / "release" / "biped"))
    if not path.is_file():
        pytest.fail(
            f"no biped binary at {path}: run `cargo build --release -p biped` "
            "in the repository (or set BIPED_BIN)"
        )
    return path
