"""An engineer's review and apply of a proposal from the web faceplate, against ``smcrt
run`` (its own runtime: the apply writes over its config), and the trend's axes; a real
browser (headless chromium through selenium) where the page is under test, the plain HTTP
client for the server's refusals.

The proposals are made by :func:`runtime.commission.proposal.make_proposal` on the test's
config (what ``smcrt bumptest`` writes, ``cfg.tic1.proposal.yaml`` beside ``cfg.yaml``) and
fragments ``{loops: {tic1: {...}}}`` under the same pattern."""

from __future__ import annotations

import json
import math
import re
import urllib.parse

import pytest

from runtime.control_client import request
from tests.peers import policy
from tests.web.conftest import Client, serve

try:
    from selenium.webdriver.common.by import By
except ImportError:                         # the test extra has it
    if policy("SMCRT_BROWSER") == "require":
        raise
    By = None

NEW_MODEL = {"kind": "foptd", "gain": 1.25, "tau": 1.6, "dead_time": 5.0}


@pytest.fixture(scope="module")
def rt(tmp_path_factory):
    """A runtime of its own: the applies write over its config."""
    yield from serve(tmp_path_factory, "apply")


def bumptest_proposal(rt) -> str:
    """``cfg.tic1.proposal.yaml``: tic1's model :data:`NEW_MODEL` (tuning ``auto`` stays:
    recomputed for it), as ``smcrt bumptest`` writes it."""
    from runtime.commission.proposal import make_proposal
    from runtime.config.validate import load_config
    from runtime.models import ProcessModel

    dest = rt.config.with_name("cfg.tic1.proposal.yaml")
    m = NEW_MODEL
    make_proposal(load_config(rt.config), "tic1",
                  ProcessModel(m["kind"], m["gain"], m["tau"], m["dead_time"]), {}, dest=dest,
                  model_comments=["identified by a bump test (tests/web)"])
    return dest.name


def fragment(rt, label: str, keys: dict) -> str:
    """``cfg.tic1.LABEL.proposal.yaml``: the fragment ``{loops: {tic1: keys}}``."""
    dest = rt.config.with_name(f"cfg.tic1.{label}.proposal.yaml")
    dest.write_text(json.dumps({"loops": {"tic1": keys}}) + "\n", encoding="utf-8")
    return dest.name


def engineer(rt) -> Client:
    c = Client(rt.url)
    assert c.login("erin", "engineer pw") == 200
    return c


def review(c: Client, name: str, loop: str = "tic1"):
    status, _, body = c.get(f"/api/loops/{loop}/proposals/review?name="
                            + urllib.parse.quote(name))
    return status, json.loads(body)


# ------------------------------------------------------------------------ the browser
def browser_helpers():
    from tests.web.test_browser import _text, _wait, login, open_faceplate, screenshot
    return _text, _wait, login, open_faceplate, screenshot


@pytest.mark.browser
def test_an_engineer_reviews_and_applies_a_bumptest_proposal(rt, browser, tmp_path):
    _text, _wait, login, open_faceplate, screenshot = browser_helpers()
    name = bumptest_proposal(rt)
    before = rt.status()["loops"]["tic1"]
    assert before["model"]["gain"] == 1.0
    b = browser
    login(b, rt, "erin")
    open_faceplate(b, "tic1")
    row = f'#proposal-list tr[data-name="{name}"]'
    _wait(b, lambda: b.find_elements(By.CSS_SELECTOR, row))
    b.find_element(By.CSS_SELECTOR, row + " button.review").click()
    gain = '#review-changes tr[data-path="loops.tic1.model.gain"]'
    _wait(b, lambda: b.find_elements(By.CSS_SELECTOR, gain))
    assert _text(b, gain + " td.old") == "1" and _text(b, gain + " td.new") == "1.25"
    assert _text(b, gain + " td.how") == "online (law)"
    paths = [e.get_attribute("data-path")
             for e in b.find_elements(By.CSS_SELECTOR, "#review-changes tbody tr")]
    assert {"loops.tic1.model.tau", "loops.tic1.model.dead_time"} <= set(paths)
    assert all(p.startswith("loops.tic1.") for p in paths)       # nothing else changes
    assert _text(b, "#review-message").startswith("dry run: ")
    assert rt.status()["loops"]["tic1"]["model"] == before["model"]   # a review applies nothing
    b.execute_script("document.getElementById('proposals').scrollIntoView()")
    b.set_window_size(1280, 1000)
    screenshot(b, tmp_path, "web-apply-review.png")
    b.find_element(By.ID, "apply-button").click()
    _wait(b, lambda: b.find_element(By.ID, "apply-confirm").is_displayed())
    assert _text(b, "#apply-confirm-text") == (
        f"Apply {name} to the running runtime ({len(paths)} online changes)?")
    assert rt.status()["loops"]["tic1"]["model"] == before["model"]   # not before confirmation
    b.find_element(By.ID, "apply-confirm-yes").click()
    _wait(b, lambda: _text(b, "#apply-message").startswith("applied: "), 90)
    assert "change(s) applied" in _text(b, "#apply-message")
    after = rt.status()["loops"]["tic1"]               # read back through the control socket
    assert after["model"] == NEW_MODEL and after["tuning"] != before["tuning"]
    assert after["mode"] == before["mode"]
    _wait(b, lambda: '"gain":1.25' in _text(b, "#fp-model"))
    assert rt.config.read_text() == rt.config.with_name(name).read_text()   # what a restart runs
    log = "".join(rt.err)
    assert "reload from web:erin: loops.tic1.model.gain: 1.0 -> 1.25" in log
    assert re.search(rf"apply of \S*{re.escape(name)} from web:erin: \d+ change\(s\) applied",
                     log)
    # the same proposal again: what runs already
    status, out = review(engineer(rt), name)
    assert status == 200 and out["message"] == "no change: the proposal is what runs"


@pytest.mark.browser
def test_a_refused_proposal_shows_why_and_changes_nothing(rt, browser):
    _text, _wait, login, open_faceplate, _ = browser_helpers()
    restart = fragment(rt, "law", {"law": "pid"})
    invalid = fragment(rt, "invalid", {"op_high": "lots"})
    text, st0 = rt.config.read_text(), rt.status()["loops"]["tic1"]
    b = browser
    login(b, rt, "erin")
    open_faceplate(b, "tic1")
    for name, words in ((restart, "refused: a fragment may change one running loop's online "
                                  "settings only: law: a different law kind"),
                        (invalid, "refused: 1 validation error(s): nothing changed")):
        row = f'#proposal-list tr[data-name="{name}"]'
        _wait(b, lambda: b.find_elements(By.CSS_SELECTOR, row))
        b.find_element(By.CSS_SELECTOR, row + " button.review").click()
        _wait(b, lambda: _text(b, "#review-title") == "Review of " + name
              and _text(b, "#review-message"))
        assert _text(b, "#review-message").startswith(words)
        assert "refused" in b.find_element(By.ID, "review-message").get_attribute("class")
        assert not b.find_element(By.ID, "apply-button").is_enabled()
        issues = _text(b, "#review-issues")
        if name == invalid:
            assert "op_high" in issues and "cfg.tic1.invalid.proposal.yaml" in issues
        else:
            assert "loops.tic1.law: a different law kind" in issues
        # applied anyway (the page's own script, the session's token): the server refuses
        out = b.execute_async_script("""
            const done = arguments[arguments.length - 1];
            fetch('/api/loops/tic1/proposals/apply', {method: 'POST', headers: {'Content-Type':
                  'application/json', 'X-CSRF-Token': state.session.csrf},
                  body: JSON.stringify({name: arguments[0]})})
              .then(r => r.json().then(j => done([r.status, j.message])));""", name)
        assert out[0] == 409 and ("refused: " + out[1].removeprefix("refused: ")).startswith(
            words), out
    assert rt.config.read_text() == text
    st = rt.status()["loops"]["tic1"]
    assert (st["law"], st["model"], st["tuning"], st["op_limits"]) == \
        (st0["law"], st0["model"], st0["tuning"], st0["op_limits"])


@pytest.mark.browser
def test_an_apply_answer_names_the_changes_a_restart_still_has_to_make(rt, browser):
    """After ``smcrt reload --partial`` of a restart-only change (the scan period), an apply
    from the page is applied and its answer says what awaits a restart."""
    import subprocess
    import sys
    _text, _wait, login, open_faceplate, _ = browser_helpers()
    text = rt.config.read_text()
    assert "period: 0.05\n" in text
    rt.config.write_text(text.replace("period: 0.05\n", "period: 0.1\n"))
    out = subprocess.run([sys.executable, "-m", "runtime.cli.main", "reload", "--partial",
                          "--socket", str(rt.sock)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "scan.period: 0.05 -> 0.1  [RESTART: " in out.stdout, \
        out.stdout + out.stderr
    b = browser
    login(b, rt, "erin")
    open_faceplate(b, "tic1")
    _wait(b, lambda: b.find_elements(By.CSS_SELECTOR, "#proposal-list tbody tr"))
    name = fragment(rt, "pending", {"op_high": 2.5})       # written while the page is open
    row = f'#proposal-list tr[data-name="{name}"]'
    assert not b.find_elements(By.CSS_SELECTOR, row)
    b.find_element(By.ID, "proposals-refresh").click()
    _wait(b, lambda: b.find_elements(By.CSS_SELECTOR, row))
    b.find_element(By.CSS_SELECTOR, row + " button.review").click()
    _wait(b, lambda: b.find_elements(By.CSS_SELECTOR,
                                     '#review-changes tr[data-path="loops.tic1.op_high"]'))
    assert [e.get_attribute("data-path") for e in
            b.find_elements(By.CSS_SELECTOR, "#review-changes tbody tr")] == ["loops.tic1.op_high"]
    b.find_element(By.ID, "apply-button").click()
    b.find_element(By.ID, "apply-confirm-yes").click()
    _wait(b, lambda: _text(b, "#apply-message").startswith("applied: "), 90)
    assert _text(b, "#apply-message").endswith(
        "; restart pending (earlier partial reloads): scan.period")
    assert rt.status()["loops"]["tic1"]["op_limits"] == [-2.0, 2.5]
    assert "op_high: 2.5" in rt.config.read_text()


@pytest.mark.browser
def test_trend_axes_have_nice_ticks_units_and_wall_clock_times(rt, browser):
    _text, _wait, login, open_faceplate, _ = browser_helpers()
    b = browser
    login(b, rt, "alice")
    open_faceplate(b, "tic2")
    assert not b.find_element(By.ID, "proposals").is_displayed()     # an operator's page
    _wait(b, lambda: b.execute_script("return state.axes && state.trend.t.length > 30"))
    axes = b.execute_script("return state.axes")
    assert (axes["left"]["unit"], axes["right"]["unit"]) == ("degC", "%")
    for side in ("left", "right"):
        step, labels = axes[side]["step"], [float(v) for v in axes[side]["labels"]]
        mant = step / 10 ** math.floor(math.log10(step) + 1e-9)
        assert min(abs(mant - m) for m in (1, 2, 5)) < 1e-9, (side, step)
        assert 2 <= len(labels) <= 12
        assert all(abs(b2 - a - step) < step * 1e-6 for a, b2 in zip(labels, labels[1:]))
        assert all(abs(v / step - round(v / step)) < 1e-6 for v in labels)
    times = axes["time"]["labels"]
    assert times and all(re.fullmatch(r"([01]\d|2[0-3]):[0-5]\d:[0-5]\d", t) for t in times)
    secs = [int(t[:2]) * 3600 + int(t[3:5]) * 60 + int(t[6:]) for t in times]
    step = axes["time"]["step"]
    assert all(s % step == 0 for s in secs) and all(
        (b2 - a) % 86400 == step for a, b2 in zip(secs, secs[1:]))
    # the values the page draws between them: niceAxis on a known span
    got = b.execute_script("return niceAxis(0.03, 0.97, 5)")
    assert (got["step"], got["labels"]) == (0.2, ["0.0", "0.2", "0.4", "0.6", "0.8", "1.0"])
    got = b.execute_script("return niceAxis(-12, 230, 5)")
    assert (got["step"], got["labels"][0], got["labels"][-1]) == (50, "-50", "250")


# ------------------------------------------------------------------------ the server
def test_an_operator_is_refused_with_403_and_a_viewer_sees_none(rt):
    name = bumptest_proposal(rt)
    text = rt.config.read_text()
    alice = Client(rt.url)
    assert alice.login("alice", "operator pw") == 200
    status, _, body = alice.post_json("/api/loops/tic1/proposals/apply", {"name": name})
    assert status == 403, body
    assert json.loads(body)["message"] == "alice (operator) may not review or apply proposals"
    assert alice.get("/api/loops/tic1/proposals")[0] == 403
    assert review(alice, name)[0] == 403
    victor = Client(rt.url)
    assert victor.login("victor", "viewer pw") == 200
    assert victor.get("/api/loops/tic1/proposals")[0] == 403
    assert "apply" not in json.loads(alice.get("/api/session")[2])["may"]
    assert "apply" in json.loads(engineer(rt).get("/api/session")[2])["may"]
    # and an engineer's POST without the CSRF token
    status, _, _ = engineer(rt).post_json("/api/loops/tic1/proposals/apply", {"name": name},
                                          csrf=None)
    assert status == 403
    assert rt.config.read_text() == text
    assert not [ln for ln in rt.err if "web:alice" in ln and "apply" in ln]


def test_only_names_the_runtime_lists_are_accepted(rt, tmp_path):
    name = bumptest_proposal(rt)
    outside = rt.config.parent.parent / "x.yaml"            # a whole config, one level up
    outside.write_text(rt.config.read_text().replace("op_high: 3.0", "op_high: 2.5"))
    link = rt.config.with_name("cfg.tic1.link.proposal.yaml")
    link.symlink_to(outside)
    other = rt.config.with_name("other.tic1.proposal.yaml")   # another config's
    other.write_text(rt.config.with_name(name).read_text())
    text = rt.config.read_text()
    e = engineer(rt)
    status, _, body = e.get("/api/loops/tic1/proposals")
    listed = [p["name"] for p in json.loads(body)["proposals"]]
    assert status == 200 and name in listed
    assert link.name not in listed and other.name not in listed
    assert json.loads(e.get("/api/loops/fic3/proposals")[2])["proposals"] == []
    for bad in ("../x.yaml", str(outside), "cfg.tic1.proposal.yaml/../../x.yaml", link.name,
                other.name, "..", ""):
        status, _, body = e.post_json("/api/loops/tic1/proposals/apply", {"name": bad})
        out = json.loads(body)
        assert status in (400, 404) and not out["ok"], (bad, out)
        assert review(e, bad)[0] in (400, 404)
    status, _, body = e.post_json("/api/loops/tic1/proposals/apply", {"name": "../x.yaml"})
    assert json.loads(body)["message"].startswith(
        "'../x.yaml' is not a proposal for loop tic1 beside cfg.yaml (listed: ")
    # a listed name of another loop's faceplate
    assert e.post_json("/api/loops/fic3/proposals/apply", {"name": name})[0] == 404
    # the control socket refuses it itself, whatever a client of it sends
    r = request(rt.sock, {"op": "apply", "name": "../x.yaml", "source": "web:erin"})
    assert not r["ok"] and "is not a proposal" in r["error"]
    r = request(rt.sock, {"op": "proposals", "source": "web:erin; rm"})
    assert not r["ok"] and r["error"].startswith("source must be web:<user>")
    assert rt.config.read_text() == text


def test_one_review_at_a_time_while_the_runtime_does_not_answer(rt):
    """With the scan's process stopped (SIGSTOP) its control socket answers nobody: of two
    reviews sent together, one waits for the runtime and the other is refused at once (503,
    one at a time); after SIGCONT the first gets its answer."""
    import os
    import signal
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    name = bumptest_proposal(rt)
    clients = [engineer(rt), engineer(rt)]
    os.kill(rt.proc.pid, signal.SIGSTOP)
    try:
        with ThreadPoolExecutor(2) as pool:
            futures = [pool.submit(review, c, name) for c in clients]
            done, waiting = wait(futures, timeout=50, return_when=FIRST_COMPLETED)
            assert len(done) == 1 and len(waiting) == 1
            status, out = done.pop().result()
            assert status == 503 and out["message"].startswith(
                "another review or apply of a proposal is under way")
            os.kill(rt.proc.pid, signal.SIGCONT)
            status, out = waiting.pop().result(timeout=60)
    finally:
        os.kill(rt.proc.pid, signal.SIGCONT)
    assert status == 200 and out["ok"], out
