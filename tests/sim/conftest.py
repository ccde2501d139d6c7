"""Shared fixtures for the simulation tests: the board files as shipped, and fresh ArmSims."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from app.sim.arm import ArmConfig, ArmSim
from app.sim.boards import PegBoardSpec, WireBoard, load_peg_board, load_tools, load_wire_boards
from app.sim.irb120 import ToolSet


@pytest.fixture(scope="session")
def tools() -> ToolSet:
    return load_tools()


@pytest.fixture(scope="session")
def peg_spec() -> PegBoardSpec:
    return load_peg_board()


@pytest.fixture(scope="session")
def wire_boards() -> dict[str, WireBoard]:
    return load_wire_boards()


@pytest.fixture
def pin_sim() -> Iterator[ArmSim]:
    with ArmSim(tool="pin") as sim:
        yield sim


@pytest.fixture
def ring_sim() -> Iterator[ArmSim]:
    with ArmSim(tool="ring") as sim:
        yield sim


@pytest.fixture
def free_sim() -> Iterator[ArmSim]:
    """A pin arm with a workspace box larger than its reach, so only joint limits constrain it."""
    from app.sim.boards import Box

    with ArmSim(ArmConfig(workspace=Box((-2000.0, -2000.0, -2000.0), (2000.0, 2000.0, 2000.0))), tool="pin") as sim:
        yield sim
