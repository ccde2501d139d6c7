"""Two stations, one study: two `python -m app` processes (sites A and B) on one real PostgreSQL database.

What issue 16 measured going wrong with two sites on one database, here as assertions: subjects enrolled
at the same moment from both stations must split exactly 10/10 (A3.1: half start with interface 1), each
site's observer eye check must land on that site's running trial, the audit chain written by both must
verify, a subject code taken at one site is a 409 naming it at the other, and one export holds both sites.
"""

from __future__ import annotations

import csv
import io
import os
import subprocess
import sys
import threading
from pathlib import Path

import httpx
import pytest

from tests.app.station_process import REPO, auth, script_token, station_process

pytestmark = [pytest.mark.postgres, pytest.mark.slow]  # two station processes on one PostgreSQL

N_PER_SITE = 10  # the 20 subjects, half from each station
START_S = 240.0  # two stations start on a shared 2-core machine: allow for load


@pytest.fixture
def shared_url(test_databases) -> str:
    url = test_databases.new("postgresql")
    yield url
    test_databases.drop(url)


def _env(url: str, site: str) -> dict[str, str]:
    # what two sites share is the database: no devices (two whole stations beside the other worker's tests
    # took 51-125 s of a 2-core machine), and the arm over EGM with no controller yet, so the loop waits
    # for it and costs nothing (trials are made and refused here, none runs on the loop)
    return {"STATION_DATABASE_URL": url, "STATION_SITE": site, "STATION_PEDAL_PORT": "none",
            "STATION_BUTTONS_PORT": "none", "STATION_BOARD_PORT": "none", "STATION_ARM": "egm",
            "STATION_ARM_PORT": "0"}


def _csv_rows(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


def test_two_sites_share_one_study(tmp_path: Path, shared_url: str) -> None:
    with (station_process(tmp_path / "a", extra_env=_env(shared_url, "A"), account="script_a",
                          start_timeout_s=START_S, pedal=False) as (_pa, a),
          station_process(tmp_path / "b", extra_env=_env(shared_url, "B"), account="script_b",
                          start_timeout_s=START_S, pedal=False) as (_pb, b)):
        study = httpx.post(f"{a}/api/studies", json={"name": "shared", "seed": 11}, headers=auth(a), timeout=30)
        assert study.status_code == 201, study.text
        study_id = study.json()["id"]

        # 20 subjects at the same moment: a barrier releases all 20 posts together, 10 to each station
        barrier = threading.Barrier(2 * N_PER_SITE)
        answers: list[httpx.Response] = []
        lock = threading.Lock()

        def enrol(base: str, code: str) -> None:
            with httpx.Client(headers=auth(base), timeout=120) as client:
                barrier.wait()
                r = client.post(f"{base}/api/studies/{study_id}/subjects", json={"code": code, "sex": "female"})
            with lock:
                answers.append(r)

        threads = [threading.Thread(target=enrol, args=(base, f"{site}{i:02d}"))
                   for i in range(N_PER_SITE) for site, base in (("A", a), ("B", b))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(180)
        refused = [r.text for r in answers if r.status_code != 201]
        assert len(answers) == 2 * N_PER_SITE and not refused, refused
        subjects = httpx.get(f"{b}/api/studies/{study_id}/subjects", headers=auth(b), timeout=30).json()
        groups = [s["schedule"]["counterbalance_group"] for s in subjects]
        assert sorted(groups).count(1) == N_PER_SITE and groups.count(2) == N_PER_SITE, groups
        # the order of arrival is recorded: every subject has its own index, 0..19, none taken twice
        assert sorted(s["schedule"]["subject_index"] for s in subjects) == list(range(2 * N_PER_SITE))
        assert {s["code"][0]: s["site"] for s in subjects} == {"A": "A", "B": "B"}

        # a code taken at site A is refused at site B, with a 409 that names site A
        dup = httpx.post(f"{b}/api/studies/{study_id}/subjects", json={"code": "A03", "sex": "male"},
                         headers=auth(b), timeout=30)
        assert dup.status_code == 409, dup.text
        assert "site A" in dup.json()["detail"]

        # one trial running at each site at once; each observer posts an eye check with no trial id
        by_code = {s["code"]: s["id"] for s in subjects}
        trials = {}
        for site, base in (("A", a), ("B", b)):
            r = httpx.post(f"{base}/api/subjects/{by_code[f'{site}00']}/trials",
                           json={"task": "peg", "interface": "pedal", "phase": "practice"},
                           headers=auth(base), timeout=30)
            assert r.status_code == 201, r.text
            assert r.json()["site"] == site
            trials[site] = r.json()["id"]
        for site, base in (("A", a), ("B", b)):
            seen = httpx.get(f"{base}/api/observer/trial", headers=auth(base), timeout=30).json()
            assert seen["trial_id"] == trials[site]
            for kind in ("eye_check_start", "eye_check_stop"):
                r = httpx.post(f"{base}/api/events", json={"type": kind, "source": "observer"},
                               headers=auth(base), timeout=30)
                assert r.status_code == 201, r.text
                assert r.json()["trial_id"] == trials[site] and r.json()["site"] == site
        for site, base in (("A", a), ("B", b)):
            trial = httpx.get(f"{base}/api/trials/{trials[site]}", headers=auth(base), timeout=30).json()
            assert trial["eye_checks_count"] == 1, (site, trial)
        # a trial of site B named from site A is refused: A's observer cannot write on B's trial
        wrong = httpx.post(f"{a}/api/events", json={"type": "eye_check_start", "source": "observer",
                                                      "trial_id": trials["B"]}, headers=auth(a), timeout=30)
        assert wrong.status_code == 409, wrong.text
        assert "site B" in wrong.json()["detail"]
        # nor can A's arm run B's trial (its ticks would be recorded as B's subject's)
        foreign = httpx.post(f"{a}/api/trials/{trials['B']}/run", json={}, headers=auth(a), timeout=30)
        assert foreign.status_code == 409 and "site B" in foreign.json()["detail"], foreign.text

        # one export of the shared study from either station, the site on every row; per site as a filter
        # (by the admin: only the admin exports; one account of the shared database, valid at both sites)
        admin_env = {**os.environ, "PYTHONPATH": str(REPO), **_env(shared_url, "A")}
        admin = {"Authorization": f"Bearer {script_token(admin_env, tmp_path, account='admin', role='admin')}"}
        export = httpx.get(f"{a}/api/export/trials.csv", headers=admin, timeout=60)
        assert export.status_code == 200
        rows = _csv_rows(export.text)
        assert sorted(r["site"] for r in rows) == ["A", "B"]
        for name in ("subjects", "events", "audit_log", "questionnaires"):
            table = _csv_rows(httpx.get(f"{b}/api/export/{name}.csv", headers=admin, timeout=60).text)
            assert all(r["site"] in ("A", "B") for r in table), name
        only_b = _csv_rows(httpx.get(f"{a}/api/export/events.csv", params={"site": "B"}, headers=admin,
                                     timeout=60).text)
        assert only_b and {r["site"] for r in only_b} == {"B"}
        assert {r["trial_id"] for r in only_b if r["trial_id"]} == {str(trials["B"])}  # no trial of A's
        assert sorted(r["type"] for r in only_b if r["type"].startswith("eye_check")) == [
            "eye_check_start", "eye_check_stop"]

    # the audit chain both stations wrote into verifies as a whole
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    verify = subprocess.run([sys.executable, "-m", "app", "audit", "verify", "--database-url", shared_url],
                            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    assert "audit chain ok" in verify.stdout
