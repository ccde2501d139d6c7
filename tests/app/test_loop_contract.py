"""Both control loops keep one contract (`app/loop.py`): the thread and the process, method by method."""

from __future__ import annotations

import inspect

import pytest

from app.control_process import LinkView, TeleopProcess
from app.loop import ControlLoop, FrameSource
from app.teleop import Teleop

MEMBERS = sorted({*ControlLoop.__annotations__, *(n for n in vars(ControlLoop) if not n.startswith("_"))})


def _params(fn) -> list[tuple[str, object, bool]]:
    """(name, kind, has a default) of each parameter but self."""
    sig = inspect.signature(fn)
    return [(p.name, p.kind, p.default is not inspect.Parameter.empty)
            for p in sig.parameters.values() if p.name != "self"]


@pytest.mark.parametrize("impl", [Teleop, TeleopProcess], ids=["thread", "process"])
@pytest.mark.parametrize("name", sorted(n for n in MEMBERS if callable(getattr(ControlLoop, n, None))))
def test_every_request_has_the_contracts_signature(impl, name: str) -> None:
    assert hasattr(impl, name), f"{impl.__name__} lacks {name}"
    want = _params(getattr(ControlLoop, name))
    got = [p for p in _params(getattr(impl, name)) if p[0] != "timeout"]  # start's own wait, optional
    assert got == want, f"{impl.__name__}.{name}{inspect.signature(getattr(impl, name))}"


def test_the_contract_names_what_the_station_uses() -> None:
    for name in ("estop", "reset_estop", "hold", "start_run", "stop_run", "snapshot", "set_tare", "figures"):
        assert name in MEMBERS


def test_the_child_link_view_is_a_frame_source() -> None:
    view: FrameSource = LinkView()
    assert view.latest is None and view.connected is False
