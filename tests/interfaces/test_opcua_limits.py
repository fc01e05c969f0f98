"""OPC UA limits (runtime/opcua_limits.py, enforced by runtime/opcua_stack.py): sessions per
connection and in total, orphaned sessions expiring, a dropped connection's sessions freed,
revised timeouts, subscription and queue parameters, operations per request and the
OperationLimits nodes. A real server on a real-time rig; asyncua clients, the attacker's on
the low-level session services so that it can open many sessions on one connection."""

from __future__ import annotations

import asyncio
import time
from types import SimpleNamespace

import pytest

asyncua = pytest.importorskip("asyncua")
from asyncua import Client, ua  # noqa: E402
from asyncua.common.utils import create_nonce  # noqa: E402

from runtime.opcua_limits import (  # noqa: E402
    OpcUaLimits, SessionTable, TooManySessions, revise_monitored_item, revise_session_timeout,
    revise_subscription)
from runtime.opcua_server import OpcUaServer  # noqa: E402
from tests.interfaces.helpers import running_opcua  # noqa: E402

NS = "urn:smc-runtime"
LIMITS = OpcUaLimits(max_sessions=4, max_sessions_per_connection=2, min_session_timeout=0.5,
                     max_session_timeout=1.5, max_subscriptions_per_session=2,
                     max_monitored_items_queue=7, max_nodes_per_read=20,
                     max_nodes_per_browse=5, max_subscription_lifetime=60.0)


def run(coro):
    return asyncio.run(coro)


# ------------------------------------------------------------------------- pure parts
def test_session_timeouts_are_revised_into_the_configured_range():
    lim = OpcUaLimits(min_session_timeout=10, max_session_timeout=600)
    assert revise_session_timeout(lim, 3_600_000) == 600_000      # asyncua's 1 h asked
    assert revise_session_timeout(lim, 60_000) == 60_000
    assert revise_session_timeout(lim, 1) == 10_000
    for no_wish in (0, -5, float("nan")):
        assert revise_session_timeout(lim, no_wish) == 600_000


def test_subscription_parameters_are_revised():
    lim = OpcUaLimits(min_publishing_interval=0.05, max_subscription_lifetime=60.0)

    def revised(interval, lifetime, keep_alive):
        p = SimpleNamespace(RequestedPublishingInterval=interval, RequestedLifetimeCount=lifetime,
                            RequestedMaxKeepAliveCount=keep_alive)
        revise_subscription(lim, p)
        return p.RequestedPublishingInterval, p.RequestedLifetimeCount, p.RequestedMaxKeepAliveCount
    # 60 s of 500 ms intervals: 120 counts at most, keep-alive a third of that
    assert revised(500, 10_000, 3000) == (500, 120, 40)
    assert revised(500, 30, 10) == (500, 30, 10)                  # within the limits: as asked
    assert revised(500, 5, 10) == (500, 30, 10)                   # lifetime >= 3 keep-alives
    assert revised(0, 0, 0) == (50, 3, 1)                         # fastest, smallest
    assert revised(float("nan"), 100, 1)[0] == 50
    assert revised(1e9, 10, 10) == (20_000, 3, 1)                 # interval <= lifetime / 3
    q = SimpleNamespace(QueueSize=10 ** 6)
    revise_monitored_item(OpcUaLimits(max_monitored_items_queue=100), q)
    assert q.QueueSize == 100
    q.QueueSize = 0
    revise_monitored_item(OpcUaLimits(), q)
    assert q.QueueSize == 1


def test_session_table_counts_per_connection_and_in_total():
    now = [0.0]
    t = SessionTable(OpcUaLimits(max_sessions=3, max_sessions_per_connection=2),
                     clock=lambda: now[0])
    a, b = object(), object()
    t.add(a, "a1", 10)
    t.add(a, "a2", 10)
    with pytest.raises(TooManySessions, match="max_sessions_per_connection 2"):
        t.admit(a)
    t.admit(b)
    t.add(b, "b1", 10)
    with pytest.raises(TooManySessions, match="max_sessions 3"):
        t.admit(b)
    now[0] = 8.0
    t.touch("a2")
    now[0] = 10.5
    assert t.expired() == ["a1", "b1"]
    t.remove("a1")
    assert t.of(a) == ["a2"] and len(t) == 2


def test_contradicting_limits_are_config_errors():
    with pytest.raises(ValueError) as exc:
        OpcUaLimits(min_session_timeout=100, max_session_timeout=10).check()
    assert exc.value.path == ("min_session_timeout",)
    section = OpcUaServer.config_schema(limits={"max_subscription_lifetime": 0.1})
    with pytest.raises(ValueError) as exc:
        OpcUaServer.check_config(section)
    assert exc.value.path == ("limits", "max_subscription_lifetime")


# ------------------------------------------------------------------------- a server
@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with running_opcua(tmp_path_factory.mktemp("opcua"), limits=LIMITS) as (r, srv):
        yield r, srv


@pytest.fixture(scope="module")
def long_server(tmp_path_factory):
    """As :func:`server`, with sessions that live 10 min: the 999-session attack takes longer
    than 1.5 s on a loaded machine, and the first sessions would expire during it."""
    limits = LIMITS.model_copy(update={"max_session_timeout": 600.0})
    with running_opcua(tmp_path_factory.mktemp("opcua-long"), limits=limits) as (r, srv):
        yield r, srv


async def _channel(srv) -> Client:
    """A client with an open plain secure channel and no session."""
    c = Client(srv.endpoint, timeout=10)
    await c.connect_socket()
    await c.send_hello()
    await c.open_secure_channel()
    return c


async def _raw_session(c: Client, name: str) -> int:
    """CreateSession + anonymous ActivateSession on ``c``'s channel; 0 when both succeed,
    else the refusal's status code."""
    p = ua.CreateSessionParameters()
    p.ClientNonce = create_nonce(32)
    p.ClientDescription = ua.ApplicationDescription(ApplicationUri="urn:test:attacker")
    p.EndpointUrl = c.server_url.geturl()
    p.SessionName = name
    p.RequestedSessionTimeout = 3_600_000
    try:
        await c.uaclient.create_session(p)
        a = ua.ActivateSessionParameters()
        a.UserIdentityToken = ua.AnonymousIdentityToken(PolicyId="anonymous")
        await c.uaclient.activate_session(a)
    except ua.UaStatusCodeError as exc:
        return exc.code
    return 0


async def _drop(c: Client) -> None:
    """Drop the connection without closing its sessions."""
    c.uaclient.disconnect_socket()
    await asyncio.sleep(0)


async def _wait(predicate, timeout: float = 5.0) -> float:
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout:
            raise AssertionError("condition not reached")
        await asyncio.sleep(0.02)
    return time.monotonic() - t0


def test_999_sessions_on_one_connection_lock_nobody_out(long_server):
    """The issue's attack: one anonymous client creates 999 sessions on one connection; it
    gets max_sessions_per_connection of them, BadTooManySessions for the rest, and a
    well-behaved client connects and reads meanwhile; once it drops the connection, all of
    its sessions are closed."""
    _, srv = long_server
    table = srv.guard.sessions

    async def go():
        attacker = await _channel(srv)
        codes = [await _raw_session(attacker, f"s{i}") for i in range(999)]
        held = len(table)
        c = Client(srv.endpoint, timeout=10)
        async with c:
            ns = await c.get_namespace_index(NS)
            mode = await c.get_node(ua.NodeId("tic1.Mode", ns)).read_value()
            await _drop(attacker)
            freed = await _wait(lambda: len(table) == 1)
        return codes, held, mode, freed
    codes, held, mode, freed = run(go())
    assert codes[:2] == [0, 0]
    assert set(codes[2:]) == {ua.StatusCodes.BadTooManySessions} and len(codes) == 999
    assert held == 2 and mode == 1                 # SmcMode: auto
    assert freed < 2.0
    run(_wait(lambda: len(srv.guard.sessions) == 0))


def test_total_session_limit_then_freed_by_a_drop(server):
    _, srv = server

    async def go():
        a, b = await _channel(srv), await _channel(srv)
        held = [await _raw_session(a, "a1"), await _raw_session(a, "a2"),
                await _raw_session(b, "b1"), await _raw_session(b, "b2")]
        c = Client(srv.endpoint, timeout=10)
        with pytest.raises(ua.UaStatusCodeError) as exc:
            await c.connect()
        await _drop(a)
        await _wait(lambda: len(srv.guard.sessions) == 2)
        c = Client(srv.endpoint, timeout=10)
        async with c:
            ns = await c.get_namespace_index(NS)
            sp = await c.get_node(ua.NodeId("tic1.SP", ns)).read_value()
        await _drop(b)
        return held, exc.value.code, sp
    held, refused, sp = run(go())
    assert held == [0, 0, 0, 0]
    assert refused == ua.StatusCodes.BadTooManySessions
    assert sp == 1.0
    run(_wait(lambda: len(srv.guard.sessions) == 0))


def test_an_orphaned_session_expires_with_its_revised_timeout(server):
    """A connection that creates a second session orphans the first (asyncua serves a
    connection's newest session only): the first gets no request and is closed after its
    timeout (1 h asked, revised to max_session_timeout 1.5 s) while the second, used, lives."""
    _, srv = server
    table = srv.guard.sessions

    async def go():
        c = await _channel(srv)
        assert await _raw_session(c, "first") == 0
        first, = table
        assert await _raw_session(c, "second") == 0
        assert len(table) == 2
        t0 = time.monotonic()
        read = ua.ReadParameters()
        rv = ua.ReadValueId()
        rv.NodeId = ua.NodeId(ua.ObjectIds.Server_ServerStatus_State)
        rv.AttributeId = ua.AttributeIds.Value
        read.NodesToRead = [rv]
        while first in table:
            await c.uaclient.read(read)            # keeps the second one alive
            await asyncio.sleep(0.1)
            assert time.monotonic() - t0 < 5
        gone = time.monotonic() - t0
        for _ in range(20):                        # 2 s: longer than its timeout
            await c.uaclient.read(read)
            await asyncio.sleep(0.1)
        alive = len(table)
        await _drop(c)
        return first.session_timeout, gone, alive
    timeout, gone, alive = run(go())
    assert timeout == 1.5
    assert 1.4 <= gone < 3.0
    assert alive == 1
    run(_wait(lambda: len(srv.guard.sessions) == 0))


def test_requested_parameters_are_revised_and_operations_limited(server):
    _, srv = server

    async def go():
        c = Client(srv.endpoint, timeout=10)
        c.session_timeout = 3_600_000
        async with c:
            ns = await c.get_namespace_index(NS)
            session_timeout = c.session_timeout
            p = ua.CreateSubscriptionParameters(RequestedPublishingInterval=1,
                                                RequestedLifetimeCount=10 ** 6,
                                                RequestedMaxKeepAliveCount=10 ** 5,
                                                PublishingEnabled=True)
            sub = await c.uaclient.create_subscription(p, lambda _: None)
            item = ua.MonitoredItemCreateRequest()
            item.ItemToMonitor.NodeId = ua.NodeId("tic1.PV", ns)
            item.ItemToMonitor.AttributeId = ua.AttributeIds.Value
            item.RequestedParameters.ClientHandle = 1
            item.RequestedParameters.QueueSize = 10 ** 6
            items = await c.uaclient.create_monitored_items(ua.CreateMonitoredItemsParameters(
                SubscriptionId=sub.SubscriptionId, ItemsToCreate=[item]))
            await c.uaclient.create_subscription(p, lambda _: None)
            with pytest.raises(ua.UaStatusCodeError) as too_many_subs:
                await c.uaclient.create_subscription(p, lambda _: None)
            pv = c.get_node(ua.NodeId("tic1.PV", ns))
            assert len(await c.read_values([pv] * 20)) == 20
            with pytest.raises(ua.UaStatusCodeError) as too_many_reads:
                await c.read_values([pv] * 21)
            bp = ua.BrowseParameters()
            desc = ua.BrowseDescription()
            desc.NodeId = ua.NodeId("tic1", ns)
            desc.ResultMask = 63
            bp.NodesToBrowse = [desc] * 6
            with pytest.raises(ua.UaStatusCodeError) as too_many_browsed:
                await c.uaclient.browse(bp)
            ops = "Server_ServerCapabilities_OperationLimits_"
            advertised = {n: await c.get_node(ua.NodeId(getattr(ua.ObjectIds, ops + n)))
                          .read_value() for n in ("MaxNodesPerRead", "MaxNodesPerBrowse",
                                                  "MaxNodesPerWrite")}
            max_sessions = await c.get_node(
                ua.NodeId(ua.ObjectIds.Server_ServerCapabilities_MaxSessions)).read_value()
        return (session_timeout, sub, items[0], too_many_subs.value.code,
                too_many_reads.value.code, too_many_browsed.value.code, advertised, max_sessions)
    (timeout, sub, item, subs, reads, browsed, advertised, max_sessions) = run(go())
    assert timeout == 1500                                  # ms, max_session_timeout
    assert sub.RevisedPublishingInterval == 50              # min_publishing_interval
    assert sub.RevisedLifetimeCount == 1200                 # 60 s / 50 ms
    assert sub.RevisedMaxKeepAliveCount == 400
    assert item.StatusCode.is_good() and item.RevisedQueueSize == 7
    assert subs == ua.StatusCodes.BadTooManySubscriptions
    assert reads == browsed == ua.StatusCodes.BadTooManyOperations
    assert advertised == {"MaxNodesPerRead": 20, "MaxNodesPerBrowse": 5,
                          "MaxNodesPerWrite": LIMITS.max_nodes_per_write}
    assert max_sessions == 4


def test_operations_counted_on_the_encoding_before_decoding():
    """The limit is checked on the array's length field: a Browse, Read or Write request whose
    length field says more than the encoding holds is still counted (asyncua never decodes
    the 10,000 items of a refused request), and an unreadable prefix gives None (asyncua's
    own decoding then reports it)."""
    from asyncua.common.utils import Buffer
    from asyncua.ua.ua_binary import struct_to_binary

    from runtime.opcua_stack import _OPERATIONS, _operations

    def counted(service, params, cut=None):
        data = struct_to_binary(params)
        skip, _limit = _OPERATIONS[ua.NodeId(getattr(
            ua.ObjectIds, f"{service}Request_Encoding_DefaultBinary"))]
        return _operations(skip, Buffer(data[:cut] if cut else data))

    desc = ua.BrowseDescription(NodeId_=ua.NodeId(85), BrowseDirection_=ua.BrowseDirection.Both)
    browse = ua.BrowseParameters(View=ua.ViewDescription(ViewId=ua.NodeId("v", 2)),
                                 NodesToBrowse=[desc] * 10_000)
    assert counted("Browse", browse) == 10_000
    assert counted("Browse", browse, cut=60) == 10_000         # the items are not read
    assert counted("Browse", browse, cut=5) is None            # not even the view
    read = ua.ReadParameters(NodesToRead=[ua.ReadValueId(NodeId_=ua.NodeId(2258))] * 7)
    assert counted("Read", read) == 7
    write = ua.WriteParameters(NodesToWrite=[ua.WriteValue()] * 3)
    assert counted("Write", write) == 3
