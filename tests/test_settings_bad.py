"""A bad STATION_* setting is one short message and exit status 2, never a traceback (issue 23, item 8)."""

from __future__ import annotations

import pytest

from app.__main__ import main


@pytest.mark.parametrize(("env", "value", "says"), [
    ("STATION_ALLOWED_HOSTS", "not-json", "is not valid JSON"),  # before: 44 lines of pydantic-settings
    ("STATION_DATABASE_URL", "garbage://x", "sqlite:///"),  # before: a traceback at the app's start-up
    ("STATION_STUDY_FILE", "/nonexistent", "is not a file"),
])
@pytest.mark.parametrize("command", [[], ["users", "list"]])
def test_a_bad_setting_is_named_in_one_message(monkeypatch, capsys, tmp_path, env, value, says, command) -> None:
    monkeypatch.chdir(tmp_path)  # no .env of a developer's checkout
    monkeypatch.setenv("STATION_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setenv(env, value)
    assert main(command) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: bad STATION_* setting:") and says in err, err
    assert value in err and "Traceback" not in err and len(err.splitlines()) <= 6
    assert not (tmp_path / "data").exists(), "nothing was started or created"
