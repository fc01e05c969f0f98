"""Interface kinds found through the registry: a kind registered by a test (the registry
dict, or an entry point) is validated with positions, built, started and stopped by the
same code as the built-in ones, without any edit of the validator or the builder."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from drivers.base import ConfigKeyError
from runtime.config.build import build, build_interfaces
from runtime.config.loader import ConfigError
from runtime.config.validate import load_config
from runtime.interfaces import (
    ENTRY_POINT_GROUP, INTERFACES, Interface, InterfaceContext, Interfaces, InterfaceSchema,
    interface_class, known_kinds,
)

ROOT = Path(__file__).resolve().parents[2]
PAPER = (ROOT / "config" / "examples" / "paper-4.1-imsmc.yaml").read_text().split("\nsim:")[0]
HEAD = PAPER + "\ninterfaces:\n"
FIRST = HEAD.count("\n") + 1
"""The line of the first key under ``interfaces:``."""


class ProbeSchema(InterfaceSchema):
    greeting: str
    watch: list[str] = []
    log_file: str | None = None


class Probe(Interface):
    """A test interface kind (in the scan's process): records what the life cycle did to it
    in ``events``."""

    config_schema = ProbeSchema

    @classmethod
    def check_config(cls, section):
        if not section.greeting:
            raise ConfigKeyError(("greeting",), "must not be empty")

    @classmethod
    def loop_references(cls, section):
        return [(("watch", i), loop) for i, loop in enumerate(section.watch)]

    @classmethod
    def from_config(cls, section, *, executive, context):
        return cls(section, executive, context)

    def __init__(self, section, executive, context):
        self.greeting, self.executive = section.greeting, executive
        self.log_file = context.resolve(("log_file",), section.log_file) \
            if section.log_file else None
        self.events = []

    def start(self):
        if self.greeting == "fail":
            raise OSError("probe cannot start")
        self.events.append("start")

    def stop(self):
        self.events.append("stop")

    def describe(self):
        return f"probe {self.greeting}"

    def ready(self, status):
        self.events.append(("ready", status))

    def stopping(self):
        self.events.append("stopping")


@pytest.fixture
def probe(monkeypatch):
    monkeypatch.setitem(INTERFACES, "probe", f"{__name__}:Probe")
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)


def _write(tmp_path, interfaces: str) -> Path:
    p = tmp_path / "cfg.yaml"
    p.write_text(HEAD + interfaces)
    return p


def _issues(p) -> list[str]:
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    return [str(i) for i in exc.value.issues]


def test_a_registered_kind_is_validated_with_positions(tmp_path, probe):
    p = _write(tmp_path, "  probe:\n    greting: hi\n")
    assert _issues(p) == [f"{p}:{FIRST + 1}:5: interfaces.probe.greeting: required key is "
                          "missing",
                          f"{p}:{FIRST + 1}:5: interfaces.probe.greting: unknown key "
                          "(did you mean 'greeting'?)"]
    p = _write(tmp_path, "  probe:\n    greeting: ''\n")
    assert _issues(p) == [f"{p}:{FIRST + 1}:15: interfaces.probe.greeting: must not be empty"]
    p = _write(tmp_path, "  probe:\n    greeting: hi\n    watch: [tic1, tic9]\n")
    assert _issues(p) == [f"{p}:{FIRST + 2}:19: interfaces.probe.watch[1]: unknown loop "
                          "'tic9' (did you mean 'tic1'?); loops: tic1"]
    cfg = load_config(_write(tmp_path, "  probe: {greeting: hi, watch: [tic1]}\n"))
    assert cfg.schema.interfaces["probe"] == ProbeSchema(greeting="hi", watch=["tic1"])


def test_an_unknown_interface_is_refused_at_its_key(tmp_path):
    p = _write(tmp_path, "  control_socket: {}\n  opcau: {port: 4841}\n  faceplate: {}\n")
    assert _issues(p) == [f"{p}:{FIRST + 1}:3: interfaces.opcau: unknown key (did you mean "
                          "'opcua'?)",
                          f"{p}:{FIRST + 2}:3: interfaces.faceplate: unknown key"]
    p = _write(tmp_path, "  [opcua]\n")
    assert _issues(p) == [f"{p}:{FIRST}:3: interfaces: must be a mapping (got a list)"]


def test_a_registered_kind_is_built_started_and_stopped_with_the_others(tmp_path, probe):
    p = _write(tmp_path, "  probe: {greeting: hi, log_file: logs/probe.log}\n"
                         "  modbus_view: {port: 0, publish_interval: 0.2}\n")
    rt = build(load_config(p), use_retain=False, use_config_trend=False)
    ifaces = build_interfaces(rt)
    assert list(ifaces) == ["interface_process", "probe"]     # registry order (modbus_view's)
    pr, child = ifaces["probe"], ifaces["interface_process"]
    assert pr.log_file == tmp_path / "logs" / "probe.log"     # relative to the config file
    assert [k.kind for k in child.kinds] == ["modbus_view"] and child.publish_interval == 0.2
    ifaces.start()
    try:
        ifaces.ready()
        ifaces.stopping()
        [served] = child.descriptions                         # from the child, once it serves
    finally:
        ifaces.stop()
    assert served.startswith("Modbus 127.0.0.1:") and not served.endswith(":0")
    status = f"running: 1 loop(s), {served}, probe hi"
    assert pr.events == ["start", ("ready", status), "stopping", "stop"]


def test_a_failed_start_stops_those_already_started(tmp_path, probe):
    rt = build(load_config(_write(tmp_path, "  probe: {greeting: hi}\n")), use_retain=False,
               use_config_trend=False)
    ok = build_interfaces(rt)["probe"]
    bad = Probe(ProbeSchema(greeting="fail"), rt.executive,
                InterfaceContext(resolve=lambda path, value: tmp_path / value))
    ifaces = Interfaces(rt.executive, {"first": ok, "second": bad})
    with pytest.raises(OSError, match="probe cannot start"):
        ifaces.start()
    assert ok.events == ["start", "stop"] and bad.events == []


def test_socket_option_and_notify_socket_rules(tmp_path, monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    rt = build(load_config(_write(tmp_path, "  control_socket: {path: ctl/c.sock}\n")),
               use_retain=False, use_config_trend=False)
    assert list(build_interfaces(rt)) == ["control_socket"]
    assert build_interfaces(rt)["control_socket"].path == tmp_path / "ctl" / "c.sock"
    other = tmp_path / "other.sock"
    assert build_interfaces(rt, socket_path=other)["control_socket"].path == other
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "notify"))
    plain = build(load_config(_write(tmp_path, "")), use_retain=False, use_config_trend=False)
    assert list(build_interfaces(plain)) == ["systemd"]
    assert list(build_interfaces(plain, socket_path=other)) == ["systemd", "control_socket"]
    off = build(load_config(_write(tmp_path, "  systemd: {notify: false}\n")),
                use_retain=False, use_config_trend=False)
    assert list(build_interfaces(off)) == []


def test_kinds_declare_where_they_belong():
    where = {k: interface_class(k).process for k in INTERFACES}
    assert where == {"systemd": "scan", "control_socket": "scan", "interface_process": "scan",
                     "opcua": "interface", "modbus_view": "interface", "web": "interface"}


def test_registry_errors(tmp_path, monkeypatch, caplog):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    with pytest.raises(ValueError, match="unknown interface 'nope'; known: systemd, "):
        interface_class("nope")
    monkeypatch.setitem(INTERFACES, "schema_only", f"{__name__}:ProbeSchema")
    with pytest.raises(TypeError, match="is not an Interface"):
        interface_class("schema_only")
    monkeypatch.setitem(INTERFACES, "no_schema", f"{__name__}:Interface")
    with pytest.raises(TypeError, match="declares no config_schema"):
        interface_class("no_schema")
    monkeypatch.setitem(INTERFACES, "broken", "tests.interfaces.no_such_module:X")
    p = _write(tmp_path, "  broken: {}\n")
    [issue] = _issues(p)
    assert issue.startswith(f"{p}:{FIRST}:3: interfaces.broken: interface 'broken': cannot "
                            "load tests.interfaces.no_such_module:X")
    # a kind that cannot be loaded is no reason to refuse to run the others
    rt = build(load_config(_write(tmp_path, "  control_socket: {}\n")), use_retain=False,
               use_config_trend=False)
    with caplog.at_level(logging.WARNING, logger="runtime.config"):
        assert list(build_interfaces(rt)) == ["control_socket"]
    assert "interface 'broken': cannot load" in caplog.text


def test_a_kind_registered_through_an_entry_point(tmp_path, monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    dist = tmp_path / "site" / "probe_plugin-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: probe-plugin\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\n"
                                           f"probe_ep = {__name__}:Probe\n")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    assert known_kinds()[-1] == "probe_ep" and interface_class("probe_ep") is Probe
    p = _write(tmp_path, "  probe_ep: {greeting: ''}\n")
    assert _issues(p) == [f"{p}:{FIRST}:24: interfaces.probe_ep.greeting: must not be empty"]
    rt = build(load_config(_write(tmp_path, "  probe_ep: {greeting: ep}\n")), use_retain=False,
               use_config_trend=False)
    ifaces = build_interfaces(rt)
    ifaces.start()
    ifaces.stop()
    assert ifaces["probe_ep"].events == ["start", "stop"]


def test_built_in_semantic_checks_are_placed_at_their_keys(tmp_path):
    p = _write(tmp_path, "  modbus_view: {allow: [127.0.0.1, 10.0.0.300]}\n"
                         "  opcua:\n    security: [sign]\n")
    assert _issues(p) == [f"{p}:{FIRST}:36: interfaces.modbus_view.allow[1]: not an address or "
                          "network: '10.0.0.300' does not appear to be an IPv4 or IPv6 network",
                          f"{p}:{FIRST + 2}:15: interfaces.opcua.security: security "
                          "sign/sign_encrypt needs certificate and private_key"]
    p = _write(tmp_path, "  opcua: {certificate_users: {eng: eng.pem}}\n")
    assert _issues(p) == [f"{p}:{FIRST}:30: interfaces.opcua.certificate_users: "
                          "certificate_users needs the server's certificate and private_key"]
