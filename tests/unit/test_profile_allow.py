"""A remote moved by config is heard from: the shipped lab config's real platform computer
(192.168.10.21) had every reply dropped by the profile's loopback-only allow-list."""
from __future__ import annotations

from protocols.wire.profile import load_profile
from services.base.deploy import load_deploy
from services.platform.link import PlatformBridge


def test_the_lab_configs_platform_computer_is_on_its_endpoints_allow_list():
    d = load_deploy("deploy/lab.toml")
    prof, stand_in = PlatformBridge.check(d.raw["platform"]["link"], "platform.link")
    assert not stand_in
    e = prof.endpoints["platform"]
    assert e.remote == ("192.168.10.21", 47300) and "192.168.10.21" in e.allow, e.allow


def test_an_overridden_remote_joins_the_allow_list_unless_allow_is_given_or_covers_it():
    p = load_profile("pirajuba", overrides={"gps": {"remote": "10.0.0.5:5004"}})
    assert p.endpoints["gps"].allow == ["127.0.0.1", "10.0.0.5"]
    p = load_profile("pirajuba", overrides={"gps": {"remote": "10.0.0.5:5004", "allow": ["10.0.0.9"]}})
    assert p.endpoints["gps"].allow == ["10.0.0.9"]                      # as given
    p = load_profile("pirajuba", overrides={"gps": {"remote": "127.0.0.1:6004"}})
    assert p.endpoints["gps"].allow == ["127.0.0.1"]                     # already on it
    p = load_profile("pirajuba", overrides={"gps": {"local": "127.0.0.1:6005"}})
    assert p.endpoints["gps"].allow == ["127.0.0.1"]                     # the remote not moved
