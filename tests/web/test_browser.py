"""The web faceplate in a real browser (headless chromium through selenium and Debian's
chromium-driver) against ``smcrt run``: login and logout, the overview equal to ``smcrt
status``, an SP change applied and shown, a refusal shown as the block words it, MANUAL and
an OP entry with its confirmation, an alarm raised by the plant's response to a set-point
step and acknowledged, a viewer without write controls, live updates; the screenshots of
``docs/figures/``."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

from tests.peers import policy
from tests.web.conftest import DESCRIPTION, LOOPS, PV_HIGH, SP_LIMITS, USERS, until

try:
    from selenium.common.exceptions import StaleElementReferenceException
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait
except ImportError:                         # the test extra has it
    if policy("SMCRT_BROWSER") == "require":
        raise
    pytest.skip("selenium not installed (the test extra)", allow_module_level=True)

pytestmark = pytest.mark.browser

FIGURES = Path(__file__).resolve().parents[2] / "docs" / "figures"


def screenshot(b, tmp_path: Path, name: str) -> Path:
    """A PNG of the page: into ``tmp_path``, and into docs/figures/ too under
    ``SMCRT_FIGURES=write`` (how the figures of docs/operator-interfaces.md were made)."""
    out = tmp_path / name
    assert b.save_screenshot(str(out)) and out.read_bytes()[:4] == b"\x89PNG"
    if os.environ.get("SMCRT_FIGURES") == "write":
        (FIGURES / name).write_bytes(out.read_bytes())
    return out


def _wait(b, what, timeout: float = 30):
    return WebDriverWait(b, timeout, poll_frequency=0.1).until(lambda _: what())


def _text(b, css: str) -> str:
    return _retry(lambda: b.find_element(By.CSS_SELECTOR, css).text)


def _retry(fn, tries: int = 20):
    """``fn()``, again when the live update replaced the element meanwhile."""
    for _ in range(tries - 1):
        try:
            return fn()
        except StaleElementReferenceException:
            time.sleep(0.05)
    return fn()


def click(b, css: str) -> None:
    _retry(lambda: b.find_element(By.CSS_SELECTOR, css).click())


def logout(b) -> None:
    """Log out and wait for the login page (the POST's redirect) before going on: a page
    asked for before the logout's answer arrived would still be served to the old session."""
    b.find_element(By.ID, "logout-button").click()
    _wait(b, lambda: b.current_url.endswith("/login") and b.find_elements(By.CSS_SELECTOR, "input#user"))


def login(b, rt, user: str) -> None:
    b.get(rt.url + "/")
    # redirected to the login form (the index page has an element id "user" too: wait for
    # the form's input)
    _wait(b, lambda: b.find_elements(By.CSS_SELECTOR, "input#user"))
    assert b.current_url.endswith("/login")
    b.find_element(By.ID, "user").send_keys(user)
    b.find_element(By.ID, "password").send_keys(USERS[user][0])
    b.find_element(By.ID, "login-button").click()
    _wait(b, lambda: b.find_elements(By.CSS_SELECTOR, '#overview tr[data-loop="tic1"] td.pv')
          and _text(b, '#overview tr[data-loop="tic1"] td.mode'))
    assert f"{user} ({USERS[user][1]})" == _text(b, "#user")


def open_faceplate(b, loop: str = "tic1") -> None:
    b.find_element(By.CSS_SELECTOR, f'#overview tr[data-loop="{loop}"]').click()
    _wait(b, lambda: b.find_element(By.ID, "faceplate").is_displayed()
          and _text(b, "#fp-mode"))


def message(b) -> str:
    return _wait(b, lambda: (lambda t: t if t and not t.endswith("sent...") else None)(
        _text(b, "#message")))


def set_sp(b, value) -> str:
    box = b.find_element(By.ID, "sp-input")
    box.clear()
    box.send_keys(str(value))
    b.find_element(By.ID, "sp-set").click()
    return message(b)


def mode(b, name: str) -> str:
    b.find_element(By.CSS_SELECTOR, f'button.mode[data-mode="{name}"]').click()
    return message(b)


def test_login_and_logout(web_runtime, browser):
    b = browser
    b.get(web_runtime.url + "/")
    _wait(b, lambda: b.find_elements(By.ID, "password"))
    b.find_element(By.ID, "user").send_keys("alice")
    b.find_element(By.ID, "password").send_keys("not the password")
    b.find_element(By.ID, "login-button").click()
    _wait(b, lambda: "Login refused" in _text(b, "#login-message"))
    assert b.get_cookie("smcrt_session") is None
    login(b, web_runtime, "alice")
    ck = b.get_cookie("smcrt_session")
    assert ck["httpOnly"] is True and ck["sameSite"] == "Strict"
    b.find_element(By.ID, "logout-button").click()
    _wait(b, lambda: b.current_url.endswith("/login"))
    assert b.get_cookie("smcrt_session") is None
    b.get(web_runtime.url + "/")                        # the session is gone on the server
    _wait(b, lambda: b.current_url.endswith("/login"))


def test_the_overview_equals_smcrt_status(web_runtime, browser):
    b = browser
    login(b, web_runtime, "victor")
    # loops at rest show values that do not move: the page and smcrt status must agree
    def agree():
        status = web_runtime.status()["loops"]
        got, want = {}, {}
        for name, st in status.items():
            row = b.find_element(By.CSS_SELECTOR, f'#overview tr[data-loop="{name}"]')
            cell = {c: row.find_element(By.CSS_SELECTOR, "td." + c) for c in
                    ("pv", "sp", "op", "mode", "quality", "alarms", "fallback", "awaiting",
                     "law")}
            got[name] = {"pv": float(cell["pv"].get_attribute("data-value")),
                         "sp": float(cell["sp"].get_attribute("data-value")),
                         "op": float(cell["op"].get_attribute("data-value")),
                         "mode": cell["mode"].get_attribute("data-value"),
                         "quality": cell["quality"].get_attribute("data-value"),
                         "alarms": cell["alarms"].get_attribute("data-value"),
                         "fallback": cell["fallback"].get_attribute("data-value"),
                         "awaiting": cell["awaiting"].get_attribute("data-value"),
                         "law": cell["law"].text}
            want[name] = {"pv": st["pv"], "sp": st["sp_target"], "op": st["op"],
                          "mode": st["mode"], "quality": st["quality"],
                          "alarms": ",".join(st["alarms"]), "fallback": st["fallback"] or "",
                          "awaiting": str(st["awaiting_pv"]).lower(), "law": st["law"]}
        return got if got == want else None
    # the first values right away, or after the next updates (a step response still moving)
    got = _retry(lambda: until(agree, 60, every=0.5))
    assert set(got) == set(LOOPS)
    assert {g["mode"] for g in got.values()} == {"auto", "manual"}
    assert all(g["law"] == "imsmc" and g["quality"] == "good" for g in got.values())
    for name, (pu, ou, _mode) in LOOPS.items():       # the units of the points
        row = _text(b, f'#overview tr[data-loop="{name}"]')
        assert f" {pu}" in row and f" {ou}" in row
    scans0 = int(_text(b, "#scan-info").split()[1].rstrip(","))
    _wait(b, lambda: int(_text(b, "#scan-info").split()[1].rstrip(",")) > scans0 + 5)


def test_sp_change_refusal_manual_and_op_entry(web_runtime, browser):
    b = browser
    login(b, web_runtime, "alice")
    open_faceplate(b)
    assert mode(b, "auto").startswith("mode applied")
    assert set_sp(b, 0.25) == "sp applied: set point 0.25"
    assert web_runtime.status()["loops"]["tic1"]["sp_target"] == 0.25
    _wait(b, lambda: _text(b, "#fp-sp").startswith("0.25"))
    _wait(b, lambda: b.find_element(By.CSS_SELECTOR, '#overview tr[data-loop="tic1"] td.sp')
          .get_attribute("data-value") == "0.25")
    # the block's refusal, as it words it
    assert set_sp(b, 300) == f"set point 300 outside [{SP_LIMITS[0]}, {SP_LIMITS[1]}]"
    assert "refused" in b.find_element(By.ID, "message").get_attribute("class")
    assert web_runtime.status()["loops"]["tic1"]["sp_target"] == 0.25
    # OP only in MANUAL: the button is disabled in AUTO
    assert not b.find_element(By.ID, "op-set").is_enabled()
    assert mode(b, "manual").startswith("mode applied")
    _wait(b, lambda: b.find_element(By.ID, "op-set").is_enabled())
    box = b.find_element(By.ID, "op-input")
    box.clear()
    box.send_keys("1.5")
    b.find_element(By.ID, "op-set").click()
    _wait(b, lambda: b.find_element(By.ID, "op-confirm").is_displayed())
    assert _text(b, "#op-confirm-text") == "Set the output of tic1 to 1.5 OP?"
    assert web_runtime.status()["loops"]["tic1"]["op"] != 1.5     # not before confirmation
    b.find_element(By.ID, "op-confirm-yes").click()
    assert message(b).startswith("output applied")
    st = web_runtime.status()["loops"]["tic1"]
    assert st["mode"] == "manual" and st["op"] == 1.5
    _wait(b, lambda: _text(b, "#fp-op").startswith("1.5"))
    # an OP outside the limits: refused with the block's words
    box.clear()
    box.send_keys("9")
    b.find_element(By.ID, "op-set").click()
    _wait(b, lambda: b.find_element(By.ID, "op-confirm").is_displayed())
    b.find_element(By.ID, "op-confirm-yes").click()
    refused = message(b)
    assert "outside" in refused and web_runtime.status()["loops"]["tic1"]["op"] == 1.5
    lines = web_runtime.command_lines("web:alice")
    assert any("tic1 output=1.5: applied" in ln for ln in lines)
    assert any("tic1 sp=300: refused (set point 300 outside" in ln for ln in lines)
    assert mode(b, "auto").startswith("mode applied")


def test_an_alarm_raised_by_a_set_point_step_is_acknowledged(web_runtime, browser, tmp_path):
    b = browser
    login(b, web_runtime, "alice")
    open_faceplate(b)
    assert mode(b, "auto").startswith("mode applied")
    # the scenario: a step to 1.0 drives PV past pv_high 0.5 after the plant's dead time
    assert set_sp(b, 1.0) == "sp applied: set point 1"
    row = '#fp-alarms tr[data-alarm="pv_high"]'
    _wait(b, lambda: b.find_elements(By.CSS_SELECTOR, row)
          and _text(b, row + " td.state").startswith("ACTIVE, unacknowledged"), 90)
    assert PV_HIGH < web_runtime.status()["loops"]["tic1"]["pv"]
    _wait(b, lambda: b.execute_script("return state.trend && state.trend.t.length > 20"))
    b.set_window_size(1280, 1000)
    screenshot(b, tmp_path, "web-faceplate.png")
    click(b, row + " button.ack")
    assert message(b).startswith("ack applied")
    _wait(b, lambda: "unacknowledged" not in _text(b, row + " td.state")
          and "acknowledged" in _text(b, row + " td.state"))
    a = web_runtime.status()["loops"]["tic1"]["alarm_states"]["pv_high"]
    assert a["acknowledged"] and a["active"]
    assert any("tic1 ack='pv_high': applied" in ln for ln in web_runtime.command_lines("web:alice"))
    # shelve and unshelve it
    click(b, row + " button.shelve")
    assert message(b).startswith("shelve applied")
    _wait(b, lambda: "shelved by web:alice" in _text(b, row + " td.state"))
    click(b, row + " button.unshelve")
    assert message(b).startswith("unshelve applied")
    _wait(b, lambda: "shelved" not in _text(b, row + " td.state"))
    b.get(web_runtime.url + "/")
    _wait(b, lambda: "pv_high" in _text(b, '#overview tr[data-loop="tic1"] td.alarms'))
    screenshot(b, tmp_path, "web-overview.png")
    assert set_sp_back(b, web_runtime)


def set_sp_back(b, rt) -> bool:
    open_faceplate(b)
    return set_sp(b, 0.0) == "sp applied: set point 0"


def test_a_viewer_gets_no_write_controls(web_runtime, browser):
    b = browser
    login(b, web_runtime, "victor")
    open_faceplate(b)
    assert b.find_element(By.ID, "readonly-note").is_displayed()
    assert not b.find_element(By.ID, "sp-set").is_displayed()
    assert not b.find_elements(By.CSS_SELECTOR, "#fp-alarms button")
    # even a request made by the page's own script with the session's token is refused
    out = b.execute_async_script("""
        const done = arguments[arguments.length - 1];
        fetch('/api/loops/tic1/sp', {method: 'POST', headers: {'Content-Type':
              'application/json', 'X-CSRF-Token': state.session.csrf},
              body: JSON.stringify({value: 0.5})})
          .then(r => r.json().then(j => done([r.status, j.message])));""")
    assert out == [403, "victor (viewer) may not sp"]
    assert not web_runtime.command_lines("web:victor")


def test_an_engineer_changes_the_tuning_an_operator_only_sees_it(web_runtime, browser):
    b = browser
    login(b, web_runtime, "erin")
    open_faceplate(b, "fic3")
    assert b.find_element(By.ID, "tuning-form").is_displayed()
    tuning = web_runtime.status()["loops"]["fic3"]["tuning"]
    box = b.find_element(By.ID, "tuning-input")
    box.clear()
    box.send_keys(json.dumps({**tuning, "lam": 0.2}))
    b.find_element(By.ID, "tuning-set").click()
    assert message(b).startswith("tuning applied")
    assert web_runtime.status()["loops"]["fic3"]["tuning"]["lam"] == 0.2
    _wait(b, lambda: '"lam":0.2' in _text(b, "#fp-tuning"))
    box.clear()
    box.send_keys("{not json")
    b.find_element(By.ID, "tuning-set").click()
    assert message(b).startswith("tuning: not JSON")
    logout(b)
    login(b, web_runtime, "alice")
    open_faceplate(b, "fic3")
    assert not b.find_element(By.ID, "tuning-form").is_displayed()
    assert '"lam":0.2' in _text(b, "#fp-tuning")


def test_a_page_whose_session_ended_goes_to_the_login(tmp_path, browser):
    """The interface process is SIGKILLed and restarted (its sessions go with it): the open
    page notices on its event stream and shows the login form again."""
    import signal

    from tests.interfaces.helpers import children
    from tests.web.conftest import start_runtime, stop_runtime
    rt = start_runtime(tmp_path)
    try:
        b = browser
        login(b, rt, "alice")
        [child] = children(rt.proc.pid)
        os.kill(child, signal.SIGKILL)
        _wait(b, lambda: b.current_url.endswith("/login")
              and b.find_elements(By.ID, "password"), 60)
        login(b, rt, "alice")                   # the new interface process serves
        assert children(rt.proc.pid) != [child]
    finally:
        stop_runtime(rt)


def test_descriptions_and_a_live_bump_tests_progress(browser, tmp_path):
    """The overview and the faceplate show a loop's description; a bump test started on the
    running runtime (``smcrt bumptest --live``'s request on the control socket) shows its
    phase and samples on the loop's faceplate while it runs, and how it ended."""
    from runtime.commission.bumptest import BumpTestOptions
    from runtime.control_client import request
    from tests.web.conftest import start_runtime, stop_runtime

    rt = start_runtime(tmp_path)
    try:
        b = browser
        login(b, rt, "alice")
        assert _text(b, '#overview tr[data-loop="tic1"] td.description') == DESCRIPTION
        assert _text(b, '#overview tr[data-loop="fic3"] td.description') == ""
        open_faceplate(b, "tic1")
        assert _text(b, "#fp-description") == DESCRIPTION
        assert not b.find_element(By.ID, "fp-bumptest").is_displayed()
        opts = BumpTestOptions(loop="tic1", step=0.5, window=1.0, settle_timeout=5.0,
                               record_timeout=20.0, expected_gain=1.0).to_dict()
        r = request(rt.sock, {"op": "bumptest", "action": "start", "options": opts})
        assert r["ok"], r
        _wait(b, lambda: _text(b, "#fp-bumptest").startswith("Bump test running: "))
        text = _text(b, "#fp-bumptest")
        assert " samples" in text
        request(rt.sock, {"op": "bumptest", "action": "abort", "id": r["id"],
                          "reason": "enough for the test"})
        _wait(b, lambda: _text(b, "#fp-bumptest").startswith("Bump test done ("), 60)
        assert "enough for the test" in _text(b, "#fp-bumptest")
        open_faceplate_of = b.find_element(By.ID, "home")
        open_faceplate_of.click()
        _wait(b, lambda: b.find_element(By.ID, "overview-section").is_displayed())
        open_faceplate(b, "tic2")                 # another loop's faceplate: no bump test line
        assert not b.find_element(By.ID, "fp-bumptest").is_displayed()
    finally:
        stop_runtime(rt)
