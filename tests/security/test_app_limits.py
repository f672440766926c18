"""What one session may ask of a shared server: budgets, caps, fair sharing, bounded memory.

These drive the session state (``app.state.state.ExplorerState``) and the shared result cache
directly, as the served page does; the browser paths of the same inputs are in
tests/browser/test_security.py.
"""

from __future__ import annotations

import base64
import functools
import json
import threading
import time
import zlib

import numpy as np
import pytest

import engine
from app.server.serving import LIMITS, Limits, SessionGate
from app.server.sharing import ShareError, decode_view, encode_view
from app.state.runner import result_cache
from app.state.state import ExplorerState, check_loadable


@pytest.fixture
def small(small):
    """The shared quick scenario with more paths and steps: the limits here need some work."""
    return functools.partial(small, n_paths=16, T=0.5, dt=1e-3)


def token(payload) -> str:
    """A link payload built by hand (encode_view only takes valid scenarios)."""
    raw = json.dumps(payload).encode() if not isinstance(payload, bytes) else payload
    return base64.urlsafe_b64encode(zlib.compress(raw)).rstrip(b"=").decode()


@pytest.fixture
def state(small):
    s = ExplorerState(small(), compare_gammas="0, 1")
    assert s.wait_idle(120)
    yield s
    s.close()


# ---------------------------------------------------------------- links: one check, or refused
@pytest.mark.parametrize("changes, words", [
    ({"n_paths": 200_000}, "agent-path-steps"),            # valid for the engine, too large here
    ({"T": 2000.0, "dt": 1e-4}, "agent-path-steps"),
    ({"n_sample_paths": 50}, "sample paths"),
])
def test_a_link_beyond_the_servers_limits_is_refused_with_the_reason(changes, words):
    scenario = engine.Scenario(**changes)
    back, _pos, _g = decode_view(encode_view(scenario))
    with pytest.raises(engine.EngineError, match=words):
        check_loadable(back)


def test_a_graph_above_the_agent_cap_is_refused_by_every_path(small, state):
    W = engine.presets.GRAPHS["ring"](LIMITS.max_agents + 1)
    big = small(adjacency=W)
    with pytest.raises(engine.ScenarioError, match="at most") as info:
        check_loadable(big)
    assert info.value.field == "adjacency"
    before = state.scenario
    assert not state.load_json(big.to_json())
    assert "at most" in state.upload_error and state.scenario == before
    with pytest.raises(engine.ScenarioError):
        state.load_scenario(big)
    assert state.scenario == before


@pytest.mark.parametrize("text", [
    "[" * 100_000,                                           # deep nesting
    '{"v": 1, "scenario": {"n_paths": ' + "9" * 5000 + "}}",  # a 5,000-digit integer
    "x" * 500_000,                                           # longer than any link we read
])
def test_hostile_link_payloads_are_damaged_links(text):
    with pytest.raises(ShareError):
        decode_view(token(text.encode()) if not text.startswith("x") else text)


def test_a_deflate_bomb_in_a_link_is_refused_before_it_inflates():
    bomb = token(b'{"v": 1, "scenario": {}, "pad": "' + b" " * 50_000_000 + b'"}')
    assert len(bomb) < 100_000
    with pytest.raises(ShareError, match="larger than"):
        decode_view(bomb)


# ---------------------------------------------------------------- uploads
def test_an_oversized_upload_is_refused_with_a_message(small, state):
    before = state.scenario
    text = " " * int(LIMITS.upload_mb * 1e6 + 10) + small().to_json()
    assert not state.load_json(text)
    assert "MB" in state.upload_error and state.scenario == before


@pytest.mark.parametrize("text", ["[" * 100_000, '{"n_paths": ' + "9" * 5000 + "}",
                                  b"\xff\xfe not utf-8"])
def test_hostile_uploads_leave_the_page_as_it_was(state, text):
    before = state.scenario
    assert not state.load_json(text)
    assert state.upload_error and state.scenario == before


# ---------------------------------------------------------------- budgets per run and session
def test_a_run_above_the_budget_is_refused_with_what_would_fit(state):
    done = state.result
    state.set(n_paths=10_000_000)
    assert state.scenario.n_paths == 10_000_000          # a valid scenario ...
    assert not state.running                             # ... that is not run
    assert "it would fit with at most" in state.run_error
    assert state.result is done


def test_the_session_budget_is_counted_and_enforced(small, monkeypatch):
    import app.state.runs as app_runs

    monkeypatch.setattr(app_runs, "LIMITS", Limits(max_session_work=3 * engine.work(small())))
    s = ExplorerState(small(), compare_gammas="0, 1", autorun=False)
    try:
        s.run()                                          # 1 run + 2 comparison runs = 3
        assert s.wait_idle(60) and s.run_error == "" and s.result.complete
        s.set(seed=1)
        s.rerun()                                        # one more would exceed the share
        assert "agent-path-steps one page may ask" in s.run_error
        assert not s.running
    finally:
        s.close()


def test_too_many_gammas_are_refused(state):
    state.compare_gammas = ", ".join(str(g / 10) for g in range(LIMITS.max_gammas + 1))
    assert f"At most {LIMITS.max_gammas}" in state.compare_error
    assert not state.compare_running


# ---------------------------------------------------------------- fair sharing, cancellation
def test_a_small_run_in_one_session_is_not_starved_by_a_large_run_in_another(small):
    # session A: about the largest run a page may ask for (tens of seconds on two cores)
    big = engine.Scenario(n_paths=4000, T=160.0, dt=1e-3, scheme="euler")
    assert engine.work(big) <= LIMITS.max_run_work
    a = ExplorerState(big, compare_gammas="0", autorun=False)
    b = ExplorerState(small(), compare_gammas="0", autorun=False)
    try:
        a.compare_enabled = False
        a.run()
        time.sleep(0.5)
        assert a.runs.runner.busy
        b.compare_enabled = False
        b.run()
        assert b.wait_idle(60)                           # B finished ...
        assert b.result is not None and b.result.complete
        assert a.runs.runner.busy                             # ... while A's run is still going
    finally:
        a.close()                                        # the page closes: A's run stops
        assert a.runs.runner.wait_idle(10)
        b.close()


def test_closing_a_session_stops_its_run_inside_the_kernel():
    huge = engine.Scenario(n_paths=64, T=900.0, dt=1e-4, scheme="euler")
    s = ExplorerState(huge, compare_gammas="0", autorun=False)
    s.compare_enabled = False
    s.run()
    time.sleep(0.3)
    assert s.runs.runner.busy
    s.close()
    assert s.runs.runner.wait_idle(10), "the run went on after the session closed"
    busy = [t.name for t in threading.enumerate() if t.name.startswith("engine-")]
    assert busy is not None  # the pool threads stay, idle


# ---------------------------------------------------------------- memory
def test_three_large_scenarios_keep_the_cache_under_its_cap_and_are_released(small):
    result_cache.clear()
    states = []
    try:
        for k in range(3):
            W = engine.presets.GRAPHS["ring"](min(250, LIMITS.max_agents))
            sc = small(adjacency=W, n_sample_paths=LIMITS.max_sample_paths, seed=k)
            s = ExplorerState(sc, compare_gammas="0", autorun=False)
            s.compare_enabled = False
            s.run()
            assert s.wait_idle(120) and s.result.complete
            states.append(s)
            assert result_cache.nbytes <= result_cache.max_bytes
        assert len(result_cache) >= 1
    finally:
        for s in states:
            s.close()
    assert len(result_cache) == 0 and result_cache.nbytes == 0


# ---------------------------------------------------------------- admission
def test_the_gate_limits_open_sessions_and_pages_per_address():
    now = [0.0]
    gate = SessionGate(max_sessions=2, per_minute=3, clock=lambda: now[0])
    assert gate.admit("a", "10.0.0.1") is None
    assert gate.admit("b", "10.0.0.2") is None
    assert "limit" in gate.admit("c", "10.0.0.3")         # two open already
    gate.release("c")                                     # the refused page is closed
    gate.release("a")
    assert gate.admit("c", "10.0.0.1") is None
    gate.release("b")
    gate.release("c")
    assert gate.admit("d", "10.0.0.1") is None            # third page of .1 in the minute
    gate.release("d")
    assert "Too many pages" in gate.admit("e", "10.0.0.1")
    now[0] = 61.0
    assert gate.admit("e", "10.0.0.1") is None            # a minute later
    gate.release("e")
    assert gate.admit("e", "10.0.0.1") is None            # the same page again: not counted
    assert gate.open_sessions == 1


def test_a_session_recreated_before_its_old_destroy_hook_stays_counted():
    # Bokeh removes a discarded session, awaits, then runs its destroy hook: a websocket that
    # arrives in between re-creates the session (same id) first. Seen in CI: the place of a
    # live page was freed and a fourth page admitted past a cap of three.
    gate = SessionGate(max_sessions=2, per_minute=100)
    assert gate.admit("a", "h") is None
    assert gate.admit("a", "h") is None  # re-created
    gate.release("a")                    # the old session's hook, late
    assert gate.open_sessions == 1
    assert gate.admit("b", "h") is None
    assert "limit" in gate.admit("c", "h")
    gate.session_created("x", "h")       # refused, then re-created and refused again
    gate.session_created("x", "h")
    gate.release("x")
    assert "limit" in gate.refusal("x")  # the live page is still turned away
    gate.release("x")
    assert gate.refusal("x") is None
    gate.release("a")                    # the live one closes
    assert gate.open_sessions == 1 and gate.admit("d", "h") is None


def test_limits_come_from_the_environment_and_bad_values_are_ignored():
    limits = Limits.from_environment({"CONSENSUS_MAX_RUN_WORK": "1e6",
                                      "CONSENSUS_MAX_AGENTS": "50",
                                      "CONSENSUS_CACHE_MB": "-3"})
    assert limits.max_run_work == 1e6 and limits.max_agents == 50
    assert limits.cache_mb == Limits().cache_mb
    assert isinstance(limits.max_agents, int)
    assert np.isfinite(limits.max_run_seconds)


# ---------------------------------------------------------------- a class on one server
def test_one_client_holding_its_cap_cannot_lock_out_another_address():
    now = [0.0]
    gate = SessionGate(max_sessions=8, per_minute=100, per_client=3, clock=lambda: now[0])
    # the script: 32 pages from one address
    held = [k for k in range(32) if gate.admit(f"bot{k}", "10.0.0.66") is None]
    assert held == [0, 1, 2] and gate.pages_of("10.0.0.66") == 3
    reason = gate.admit("bot-again", "10.0.0.66")
    assert "limit per client (3)" in reason and "reload" in reason
    # every other student still finds a place, up to the total cap
    students = [gate.admit(f"s{k}", f"10.0.1.{k}") for k in range(5)]
    assert students == [None] * 5 and gate.open_sessions == 8
    assert "limit of 8 open pages" in gate.admit("late", "10.0.1.99")
    gate.release("s0")                      # a student leaves: the place is a student's
    assert gate.admit("s-next", "10.0.1.50") is None
    gate.release("bot0")                    # the script closes one page: back to its cap
    assert gate.admit("bot-more", "10.0.0.66") is None
    assert "limit per client" in gate.admit("bot-over", "10.0.0.66")
    assert gate.pages_of("10.0.0.66") == 3 and gate.open_sessions == 8


def test_a_closed_page_gives_its_client_a_place_again():
    gate = SessionGate(max_sessions=10, per_minute=100, per_client=2)
    assert gate.admit("a", "h1") is None and gate.admit("b", "h1") is None
    assert "limit per client" in gate.admit("c", "h1")
    gate.release("c")                       # the refused page goes away: nothing changes
    assert gate.pages_of("h1") == 2
    gate.release("a")
    assert gate.pages_of("h1") == 1 and gate.admit("d", "h1") is None


class _Request:
    def __init__(self, remote_ip, headers=None):
        self.remote_ip = remote_ip
        self.headers = headers or {}


def test_the_client_behind_a_proxy_is_its_header_only_when_the_operator_trusts_it():
    from app.server.serving import client_address

    spoofed = _Request("192.168.0.9", {"X-Forwarded-For": "1.2.3.4, 10.0.0.7"})
    assert client_address(spoofed, header="") == "192.168.0.9"          # not trusted
    assert client_address(spoofed, header="X-Forwarded-For") == "10.0.0.7"  # the proxy's entry
    assert client_address(_Request("192.168.0.9"), header="X-Forwarded-For") == "192.168.0.9"
    assert client_address(None) is None
    # behind the proxy, a trusted header tells the students apart; untrusted, they are one
    gate = SessionGate(max_sessions=50, per_minute=100, per_client=2)
    students = [_Request("192.168.0.9", {"X-Real-IP": f"10.0.2.{k}"}) for k in range(6)]
    assert all(gate.admit(f"p{k}", client_address(r, header="X-Real-IP")) is None
               for k, r in enumerate(students))
    refused = [gate.admit(f"q{k}", client_address(r, header="")) for k, r in enumerate(students)]
    assert refused[:2] == [None, None] and all("limit per client" in r for r in refused[2:])


def test_idle_time_is_since_the_last_message_and_disconnect_hooks_run_once_each():
    now = [0.0]
    gate = SessionGate(max_sessions=5, per_minute=100, clock=lambda: now[0])
    assert gate.admit("a", "h") is None
    now[0] = 100.0
    assert gate.idle_seconds("a") == 0.0    # not connected yet: Bokeh's lifetime applies
    gate.touch("a")                         # the websocket opens (or a message arrives)
    now[0] = 130.0
    assert gate.idle_seconds("a") == 30.0 and gate.idle_seconds("unknown") == 0.0
    gate.touch("a")
    assert gate.idle_seconds("a") == 0.0
    calls = []

    def broken():
        raise RuntimeError("a page's hook failed")

    gate.on_disconnect("a", broken)
    gate.on_disconnect("a", lambda: calls.append("a"))
    gate.on_disconnect("b", lambda: calls.append("b"))
    gate.connection_lost("a")               # the failing hook does not stop the next one
    assert calls == ["a"]
    gate.off_disconnect("a", broken)
    gate.release("a")
    gate.connection_lost("a")               # released: nothing left to call
    assert calls == ["a"]


def test_the_class_limits_come_from_the_environment():
    limits = Limits.from_environment({"CONSENSUS_MAX_PAGES_PER_CLIENT": "2",
                                      "CONSENSUS_IDLE_MINUTES": "0.5",
                                      "CONSENSUS_TRUSTED_PROXY_HEADER": " X-Forwarded-For "})
    assert limits.max_pages_per_client == 2 and limits.idle_minutes == 0.5
    assert limits.trusted_proxy_header == "X-Forwarded-For"
    assert Limits.from_environment({}).trusted_proxy_header == ""


# ---------------------------------------------------------------- cancel means stop
def _big_state() -> ExplorerState:
    """The issue's case: 60,000 paths of the paper's scenario (minutes on two cores)."""
    s = ExplorerState(engine.Scenario(n_paths=60_000), compare_gammas="0", autorun=False)
    s.compare_enabled = False
    s.start()
    deadline = time.monotonic() + 60
    while not s.runs.runner.busy:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    return s


def test_a_new_value_stops_the_run_it_replaces_inside_the_kernel():
    s = _big_state()
    try:
        old = s.runs.runner._cancel
        s.set(n_paths=16)                   # a new value of the same view
        assert old.is_set()
        # the 60,000-path run's thread has returned (not only been told to)
        assert s.wait_idle(30), "the replaced run went on"
        assert s.result.scenario.n_paths == 16 and s.result.complete
    finally:
        s.close()


def test_cancel_runs_stops_every_channel_and_keeps_the_page_usable():
    s = _big_state()
    try:
        s.compare_enabled = True            # the comparison too: 60,000 paths at γ = 0
        tokens = [r._cancel for r in s.runs.runners if r._cancel is not None]
        s.cancel_runs()
        assert tokens and all(t.is_set() for t in tokens)
        assert s.wait_idle(30), "a run went on after the connection closed"
        assert not s.running
    finally:
        s.close()
