"""Session settings: flags, then STEMBOT_ROBOT / ZENOH_* environment, then one-machine defaults."""

from __future__ import annotations

import argparse
import json
import time

import pytest

from common.errors import ConfigError
from common.session import BusSettings, add_bus_arguments, bus_settings, free_port, loopback, open_session


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    return parser.parse_args(list(argv))


def test_defaults_work_on_one_machine_without_a_router():
    s = bus_settings(parse(), env={})
    assert (s.mode, s.connect, s.listen, s.robot, s.multicast, s.config_file) == ("peer", [], [], "stembot", True, None)
    assert s.keys.topic("slam/pose") == "stembot/stembot/slam/pose"


def test_environment(tmp_path):
    conf = tmp_path / "z.json5"
    conf.write_text("{}")
    env = {"STEMBOT_ROBOT": "r2", "ZENOH_MODE": "peer", "ZENOH_CONNECT": "tcp/10.0.0.1:7447, tcp/10.0.0.2:7447",
           "ZENOH_LISTEN": "tcp/0.0.0.0:7448", "ZENOH_CONFIG": str(conf)}
    s = bus_settings(parse(), env=env)
    assert s.robot == "r2" and s.mode == "peer"
    assert s.connect == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"] and s.listen == ["tcp/0.0.0.0:7448"]
    assert s.config_file == str(conf)
    assert s.multicast is False  # explicit endpoints: a known topology, no scouting
    assert bus_settings(parse(), env={"ZENOH_CONNECT": "tcp/h:1", "ZENOH_MULTICAST": "on"}).multicast is True


def test_flags_override_environment():
    env = {"STEMBOT_ROBOT": "r2", "ZENOH_MODE": "router", "ZENOH_CONNECT": "tcp/a:1", "ZENOH_LISTEN": "tcp/b:2"}
    s = bus_settings(parse("--robot", "r3", "--mode", "client", "-e", "tcp/c:3", "-e", "tcp/d:4", "-l", "tcp/e:5",
                           "--no-multicast"), env=env)
    assert (s.robot, s.mode, s.connect, s.listen, s.multicast) == ("r3", "client", ["tcp/c:3", "tcp/d:4"], ["tcp/e:5"], False)


def test_connect_only_means_client():
    assert bus_settings(parse("-e", "tcp/rig:7447"), env={}).mode == "client"
    assert bus_settings(parse("-e", "tcp/rig:7447", "-l", "tcp/0.0.0.0:0"), env={}).mode == "peer"


@pytest.mark.parametrize("env, what", [
    ({"ZENOH_MODE": "banana"}, "mode"),
    ({"ZENOH_CONNECT": "localhost:7447"}, "endpoint"),
    ({"ZENOH_LISTEN": "7447"}, "endpoint"),
    ({"STEMBOT_ROBOT": "my robot"}, "robot"),
    ({"STEMBOT_ROBOT": "a/b"}, "robot"),
    ({"ZENOH_CONFIG": "/nonexistent/zenoh.json5"}, "does not exist"),
])
def test_bad_settings_raise_config_error(env, what):
    with pytest.raises(ConfigError, match=what):
        bus_settings(parse(), env=env)


def test_bad_flag_values():
    with pytest.raises(ConfigError, match="endpoint"):
        bus_settings(parse("-e", "rig:7447"), env={})
    with pytest.raises(SystemExit):
        parse("--mode", "banana")


def test_zenoh_config_carries_the_settings(tmp_path):
    conf = tmp_path / "z.json5"
    conf.write_text('{ "scouting": { "gossip": { "enabled": false } } }')
    s = BusSettings(mode="client", connect=["tcp/127.0.0.1:7447"], multicast=False, config_file=str(conf))
    z = s.to_zenoh_config()
    assert json.loads(z.get_json("mode")) == "client"
    assert json.loads(z.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(z.get_json("scouting/multicast/enabled")) is False
    assert json.loads(z.get_json("scouting/gossip/enabled")) is False  # from the file
    assert json.loads(z.get_json("connect/timeout_ms")) == -1  # a client waits for its router
    peer = BusSettings(mode="peer", listen=["tcp/127.0.0.1:0"]).to_zenoh_config()
    assert json.loads(peer.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]


def test_broken_zenoh_config_file(tmp_path):
    conf = tmp_path / "z.json5"
    conf.write_text("{ this is not json5 ")
    with pytest.raises(ConfigError, match="z.json5"):
        BusSettings(config_file=str(conf)).to_zenoh_config()


@pytest.mark.timeout(30)
def test_loopback_peers_talk():
    port = free_port()
    with open_session(loopback(port, listen=True)) as a, open_session(loopback(port)) as b:
        got = []
        sub = b.declare_subscriber("stembot/t/x", lambda s: got.append(s.payload.to_bytes()))
        pub = a.declare_publisher("stembot/t/x")
        import time

        deadline = time.monotonic() + 10
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.02)
        pub.put(b"hello")
        while not got and time.monotonic() < deadline:
            time.sleep(0.02)
        sub.undeclare()
        assert got == [b"hello"]


def _file(tmp_path, text: str) -> str:
    conf = tmp_path / "z.json5"
    conf.write_text(text)
    return str(conf)


def test_a_config_file_sets_mode_and_scouting_over_our_defaults(tmp_path):
    conf = _file(tmp_path, '{ mode: "client", // a comment, as JSON5 allows\n scouting: { multicast: { enabled: false } } }')
    s = bus_settings(parse(), env={"ZENOH_CONFIG": conf})
    assert (s.mode, s.multicast) == ("client", False)  # our defaults would say peer, multicast on
    z = s.to_zenoh_config()
    assert json.loads(z.get_json("mode")) == "client"
    assert json.loads(z.get_json("scouting/multicast/enabled")) is False
    conf = _file(tmp_path, '{ mode: "peer", scouting: { multicast: { enabled: true } } }')
    s = bus_settings(parse("-e", "tcp/h:1"), env={"ZENOH_CONFIG": conf})
    assert (s.mode, s.multicast) == ("peer", True)  # connect-only would default to a client without scouting


def test_flags_and_environment_override_the_config_file(tmp_path):
    conf = _file(tmp_path, '{ mode: "client", scouting: { multicast: { enabled: true } } }')
    s = bus_settings(parse("--mode", "peer", "--no-multicast", "--zenoh-config", conf), env={})
    assert (s.mode, s.multicast) == ("peer", False)
    s = bus_settings(parse(), env={"ZENOH_CONFIG": conf, "ZENOH_MODE": "router", "ZENOH_MULTICAST": "off"})
    assert (s.mode, s.multicast) == ("router", False)
    z = s.to_zenoh_config()
    assert json.loads(z.get_json("mode")) == "router" and json.loads(z.get_json("scouting/multicast/enabled")) is False


def test_what_a_config_file_leaves_out_keeps_our_defaults(tmp_path):
    conf = _file(tmp_path, '{ scouting: { gossip: { enabled: false } } }')
    s = bus_settings(parse("-e", "tcp/h:1"), env={"ZENOH_CONFIG": conf})
    assert (s.mode, s.multicast) == ("client", False)
    assert bus_settings(parse(), env={"ZENOH_CONFIG": conf}).multicast is True


def test_a_config_file_with_a_bad_mode_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="banana"):
        bus_settings(parse(), env={"ZENOH_CONFIG": _file(tmp_path, '{ mode: "banana" }')})


def test_connect_timeout_bounds_the_wait_only_when_given():
    forever = BusSettings(mode="client", connect=["tcp/127.0.0.1:7447"]).to_zenoh_config()
    assert json.loads(forever.get_json("connect/timeout_ms")) == -1  # services wait for their router
    assert json.loads(forever.get_json("connect/exit_on_failure")) is False
    for mode in ("client", "peer"):
        bounded = BusSettings(mode=mode, connect=["tcp/127.0.0.1:7447"], connect_timeout_s=2.5).to_zenoh_config()
        assert json.loads(bounded.get_json("connect/timeout_ms")) == 2500
        assert json.loads(bounded.get_json("connect/exit_on_failure")) is True
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    parser.add_argument("--timeout", dest="connect_timeout", type=float)
    assert bus_settings(parser.parse_args(["--timeout", "3"]), env={}).connect_timeout_s == 3.0
    with pytest.raises(ConfigError, match="timeout"):
        BusSettings(connect_timeout_s=0)


@pytest.mark.timeout(30)
def test_an_absent_router_fails_after_the_timeout():
    from common.errors import ConnectError

    ep = f"tcp/127.0.0.1:{free_port()}"
    with pytest.raises(ConnectError, match=ep):
        open_session(BusSettings(mode="client", connect=[ep], multicast=False, connect_timeout_s=0.5))


@pytest.mark.timeout(30)
def test_a_stop_event_ends_the_wait_for_a_router():
    import threading

    from common.errors import Interrupted

    stop = threading.Event()
    threading.Timer(0.5, stop.set).start()
    settings = BusSettings(mode="client", connect=[f"tcp/127.0.0.1:{free_port()}"], multicast=False)  # waits forever
    with pytest.raises(Interrupted):
        open_session(settings, stop)
    port = free_port()
    with open_session(loopback(port, listen=True), threading.Event()) as session:  # a stop never set: opens
        assert session.info.zid()


def test_lease_setting_and_its_errors():
    s = bus_settings(None, {"ZENOH_LEASE_MS": "400"})
    assert s.lease_ms == 400 and s.to_zenoh_config().get_json("transport/link/tx/lease") == "400"
    assert bus_settings(None, {}).lease_ms is None
    with pytest.raises(ConfigError, match="whole number"):
        bus_settings(None, {"ZENOH_LEASE_MS": "fast"})
    with pytest.raises(ConfigError, match="lease"):
        BusSettings(lease_ms=5)


def test_a_short_router_lease_makes_clients_notice_a_silent_router(procs):
    """The robot host's link-loss path, with real processes: the rig's router runs with a short
    lease (deploy/zenoh/router.json5); when it goes silent (frozen here, as a cut cable looks)
    a client sees the planner's liveliness token go long before Zenoh's default 10 s lease."""
    import signal
    import time

    from common.bus import ZenohBus

    port = free_port()
    router = procs.start("router", "-l", f"tcp/127.0.0.1:{port}", env={"ZENOH_LEASE_MS": "400"})
    buses = []
    try:
        ep = [f"tcp/127.0.0.1:{port}"]
        planner = ZenohBus(open_session(BusSettings(mode="client", connect=ep, multicast=False, connect_timeout_s=30)))
        watcher = ZenohBus(open_session(BusSettings(mode="client", connect=ep, multicast=False, connect_timeout_s=30)))
        buses += [planner, watcher]
        token = planner.token("stembot/leasetest/alive/planner")
        events: list[tuple[float, bool]] = []
        watcher.watch_alive("stembot/leasetest/alive/planner", lambda k, alive: events.append((time.monotonic(), alive)))
        deadline = time.monotonic() + 20
        while not events and time.monotonic() < deadline:
            time.sleep(0.02)
        assert events and events[0][1] is True
        t0 = time.monotonic()
        router.send_signal(signal.SIGSTOP)
        # wait less than Zenoh's default 10 s lease: only the router's short lease can end it
        while not any(not alive for _, alive in events) and time.monotonic() < t0 + 9:
            time.sleep(0.01)
        assert any(not alive for _, alive in events), "the token never went away: the router's lease was not applied"
        del token
    finally:
        router.send_signal(signal.SIGCONT)  # procs stops it at teardown
        for b in buses:
            try:
                b.close()
            except Exception:
                pass


def test_a_lost_and_regained_router_is_logged(caplog):
    """A service's log dates a cut link and its return: each router lost is a warning, each
    router (re)connected an info line."""
    import logging

    from common.session import watch_transports
    port = free_port()
    router = BusSettings(mode="router", listen=[f"tcp/127.0.0.1:{port}"], multicast=False)
    peer = BusSettings(mode="peer", connect=[f"tcp/127.0.0.1:{port}"], multicast=False)
    log = logging.getLogger("test.links")
    with caplog.at_level(logging.INFO, logger="test.links"):
        r = open_session(router)
        with open_session(peer) as s:
            listener = watch_transports(s, log)
            r.close()
            deadline = time.monotonic() + 10
            while not any("lost" in m for m in caplog.messages) and time.monotonic() < deadline:
                time.sleep(0.05)
            with open_session(router):
                while sum("connected" in m for m in caplog.messages) < 2 and time.monotonic() < deadline + 10:
                    time.sleep(0.05)
                listener.undeclare()
    connected = [r for r in caplog.records if "connected" in r.getMessage()]
    lost = [r for r in caplog.records if "lost" in r.getMessage()]
    assert len(connected) >= 2 and all(r.levelno == logging.INFO for r in connected), caplog.messages
    assert lost and all(r.levelno == logging.WARNING for r in lost) and "zenoh: router" in lost[0].getMessage()


# -- TLS (the rig's certificates: deploy/zenoh/make-credentials.sh; tests/deploy/test_deploy_tls.py) --
def _pem(tmp_path, name: str) -> str:
    p = tmp_path / name
    p.write_text("-----BEGIN CERTIFICATE-----\n-----END CERTIFICATE-----\n")
    return str(p)


def test_tls_settings_from_flags_and_environment(tmp_path):
    ca, cert, key, other = (_pem(tmp_path, n) for n in ("ca.pem", "router.pem", "router.key", "other.pem"))
    env = {"ZENOH_TLS_ROOT_CA": ca, "ZENOH_TLS_CERTIFICATE": cert, "ZENOH_TLS_PRIVATE_KEY": key}
    s = bus_settings(parse(), env=env)
    assert (s.tls_root_ca, s.tls_certificate, s.tls_private_key) == (ca, cert, key)
    s = bus_settings(parse("--tls-ca", other, "--tls-cert", other, "--tls-key", other), env=env)
    assert (s.tls_root_ca, s.tls_certificate, s.tls_private_key) == (other, other, other)
    assert bus_settings(parse(), env={}).tls_root_ca is None
    assert f"tls-ca={other}" in s.describe()


def test_tls_settings_go_to_zenoh_tls_keys(tmp_path):
    ca, cert, key = (_pem(tmp_path, n) for n in ("ca.pem", "router.pem", "router.key"))
    conf = tmp_path / "z.json5"
    conf.write_text('{ transport: { link: { tls: { verify_name_on_connect: true } } } }')
    client = BusSettings(mode="client", connect=["tls/rig:7447"], tls_root_ca=ca, config_file=str(conf)).to_zenoh_config()
    tls = json.loads(client.get_json("transport/link/tls"))
    assert tls["root_ca_certificate"] == ca and tls["verify_name_on_connect"] is True  # the file's stays
    assert tls["listen_certificate"] is None
    router = BusSettings(mode="router", listen=["tls/0.0.0.0:7447"], tls_certificate=cert,
                         tls_private_key=key).to_zenoh_config()
    tls = json.loads(router.get_json("transport/link/tls"))
    assert (tls["listen_certificate"], tls["listen_private_key"]) == (cert, key)
    plain = json.loads(BusSettings(mode="client", connect=["tcp/rig:7447"]).to_zenoh_config().get_json("transport/link/tls"))
    assert plain["root_ca_certificate"] is None


def test_tls_errors_name_the_missing_file(tmp_path):
    cert = _pem(tmp_path, "router.pem")
    with pytest.raises(ConfigError, match="TLS root CA file .*nope.pem.* does not exist"):
        bus_settings(parse("--tls-ca", str(tmp_path / "nope.pem")), env={})
    with pytest.raises(ConfigError, match="TLS private key file .*router.key.* does not exist"):
        bus_settings(parse(), env={"ZENOH_TLS_CERTIFICATE": cert, "ZENOH_TLS_PRIVATE_KEY": str(tmp_path / "router.key")})
    with pytest.raises(ConfigError, match="both a certificate and its private key"):
        BusSettings(mode="router", tls_certificate=cert)
    with pytest.raises(ConfigError, match="tls/ listener needs a certificate"):
        BusSettings(mode="router", listen=["tls/127.0.0.1:7447"]).to_zenoh_config()


def test_a_tls_router_listens_on_tls_where_it_would_on_tcp(tmp_path):
    cert, key = _pem(tmp_path, "router.pem"), _pem(tmp_path, "router.key")
    conf = _file(tmp_path, '{ mode: "router", listen: { endpoints: ["tcp/0.0.0.0:7447", "udp/0.0.0.0:7447"] } }')
    s = BusSettings(mode="router", config_file=conf, tls_certificate=cert, tls_private_key=key)
    assert s.listen_over_tls() == ["tls/0.0.0.0:7447", "udp/0.0.0.0:7447"]  # the file's listeners
    s = BusSettings(mode="router", listen=["tcp/127.0.0.1:7000"], config_file=conf, tls_certificate=cert, tls_private_key=key)
    assert s.listen_over_tls() == ["tls/127.0.0.1:7000"]  # -l stands over the file's


@pytest.mark.timeout(30)
def test_a_tls_endpoint_that_does_not_answer_says_what_to_check(tmp_path):
    from common.errors import ConnectError

    s = BusSettings(mode="client", connect=[f"tls/127.0.0.1:{free_port()}"], multicast=False,
                    tls_root_ca=_pem(tmp_path, "ca.pem"), connect_timeout_s=0.5)
    with pytest.raises(ConnectError, match="tls-ca"):
        with open_session(s):
            pass
