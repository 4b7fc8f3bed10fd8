"""The shared zenoh configuration: what every process gets by default."""

from __future__ import annotations

import json

import pytest

from contract.session import DATA_TX_QUEUE_BATCHES, DROP_WAIT_US, ZenohSettings, make_config


def _get(c, path):
    return json.loads(c.get_json(path))


def test_defaults_are_loopback_client_without_multicast():
    c = make_config(ZenohSettings())
    assert _get(c, "mode") == "client"
    assert _get(c, "scouting/multicast/enabled") is False
    assert _get(c, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _get(c, "transport/link/tx/lease") == 1000


def test_data_queue_is_deeper_than_zenohs_default():
    import zenoh

    default = json.loads(zenoh.Config().get_json("transport/link/tx/queue/size"))
    sizes = _get(make_config(ZenohSettings()), "transport/link/tx/queue/size")
    assert sizes["data"] == DATA_TX_QUEUE_BATCHES > default["data"]
    assert {k: v for k, v in sizes.items() if k != "data"} == {
        k: v for k, v in default.items() if k != "data"
    }


def test_drop_messages_wait_longer_than_zenohs_default_for_a_full_queue():
    import zenoh

    path = "transport/link/tx/queue/congestion_control/drop/wait_before_drop"
    default = json.loads(zenoh.Config().get_json(path))
    for mode in ("client", "peer", "router"):
        assert _get(make_config(ZenohSettings(mode=mode, connect=[])), path) == DROP_WAIT_US
    assert default < DROP_WAIT_US
    c = make_config(ZenohSettings(drop_wait_us=1000))  # what the simulated fleet uses
    assert _get(c, path) == 1000
    with pytest.raises(ValueError, match="drop_wait_us"):
        make_config(ZenohSettings(drop_wait_us=0))


@pytest.mark.parametrize(("mode", "close_us"), [("router", 500_000), ("client", 5_000_000)])
def test_block_close_default_per_mode(mode, close_us):
    c = make_config(ZenohSettings(mode=mode, connect=[]))
    path = "transport/link/tx/queue/congestion_control/block/wait_before_close"
    assert _get(c, path) == close_us


@pytest.mark.parametrize(
    "kw", [{"mode": "broker"}, {"connect": ["127.0.0.1:7447"]}, {"lease_ms": 10}]
)
def test_bad_settings_are_rejected(kw):
    with pytest.raises(ValueError):
        make_config(ZenohSettings(**kw))
