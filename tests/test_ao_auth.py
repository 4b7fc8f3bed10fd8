"""The simulated plant's output key (contract.ao_auth): the file, the tag, the replay guard."""

from __future__ import annotations

import multiprocessing as mp
import os
import time

import pytest

from contract import ao_auth, batch, wire


@pytest.fixture
def key_dir(tmp_path, monkeypatch):
    d = tmp_path / "keys"
    monkeypatch.setenv(ao_auth.ENV_DIR, str(d))
    return d


def test_key_file_is_made_once_owner_only(key_dir) -> None:
    k1, p = ao_auth.load_or_create("f1")
    assert p == key_dir / "f1.key" and len(k1) == ao_auth.KEY_BYTES
    assert p.stat().st_mode & 0o777 == 0o600 and key_dir.stat().st_mode & 0o777 == 0o700
    assert ao_auth.load_or_create("f1")[0] == k1  # read back, not remade
    assert ao_auth.load_or_create("f2")[0] != k1  # one key per fleet
    assert [x.name for x in key_dir.iterdir() if x.name.startswith(".")] == []  # no temp left


def test_key_file_readable_by_others_or_garbage_is_refused(key_dir) -> None:
    _, p = ao_auth.load_or_create("f1")
    p.chmod(0o644)
    with pytest.raises(ao_auth.AoKeyError, match="0600"):
        ao_auth.load_or_create("f1")
    p.chmod(0o600)
    p.write_text("not hex\n")
    with pytest.raises(ao_auth.AoKeyError, match="hex key"):
        ao_auth.load_or_create("f1")


def _make(d: str, q) -> None:
    os.environ[ao_auth.ENV_DIR] = d
    q.put(ao_auth.load_or_create("race")[0])


def test_processes_starting_together_share_one_key(key_dir) -> None:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    ps = [ctx.Process(target=_make, args=(str(key_dir), q)) for _ in range(4)]
    for p in ps:
        p.start()
    keys = {q.get(timeout=60) for _ in ps}
    for p in ps:
        p.join(10)
    assert len(keys) == 1 and keys == {ao_auth.load_or_create("race")[0]}


def _batch(key: bytes, t_ns: int, volts=(1.5, 0.1 + 0.2, 7.0), mac: str | None = None):
    ids = (0, 3, 7)
    m = ao_auth.batch_mac(key, "fl", "Dev1", 5, t_ns, ids, volts) if mac is None else mac
    return batch.DaqAoBatch(
        fleet="fl", device="Dev1", seq=5, t_ns=t_ns, set_ids=ids, voltage_v=volts, mac=m
    )


def _wire(msg):
    """The message as the simulator sees it: encoded, sent, decoded by its key."""
    key = batch.device_ao_key(msg.fleet, msg.device)
    return batch.decode_for_key(key, batch.encode(msg))


def test_tagged_batch_survives_the_wire_and_is_accepted_once() -> None:
    key = os.urandom(32)
    v = ao_auth.AoVerifier(key, "fl")
    now = time.time_ns()
    m = _wire(_batch(key, now))
    assert v.check_batch(m, now) is None
    assert v.check_batch(m, now).startswith("replayed")  # the same message again
    assert v.check_batch(_wire(_batch(key, now - 1)), now).startswith("replayed")
    assert v.check_batch(_wire(_batch(key, now + 1)), now) is None  # later: applied


@pytest.mark.parametrize(
    "change",
    ["voltage", "set", "device", "seq", "t_ns", "fleet", "other_key", "untagged"],
)
def test_any_change_or_another_key_is_refused(change) -> None:
    key = os.urandom(32)
    v = ao_auth.AoVerifier(key, "fl")
    now = time.time_ns()
    good = _batch(key, now)
    fields = {f: getattr(good, f) for f in good.__struct_fields__}
    if change == "voltage":
        fields["voltage_v"] = (1.5, 0.30000000000000004 + 1e-12, 7.0)
    elif change == "set":
        fields["set_ids"] = (0, 3, 8)
    elif change == "device":
        fields["device"] = "Dev2"
    elif change == "seq":
        fields["seq"] = 6
    elif change == "t_ns":
        fields["t_ns"] = now + 1
    elif change == "fleet":
        fields["fleet"] = "fm"
    elif change == "other_key":
        fields["mac"] = _batch(os.urandom(32), now).mac
    else:
        fields["mac"] = ""
    bad = batch.DaqAoBatch(**fields)
    want = "unauthenticated" if change == "untagged" else "bad_mac"
    assert v.check_batch(_wire(bad), now).startswith(want)
    assert v.check_batch(_wire(good), now) is None  # the refusals did not move the order


def test_stale_and_future_commands_are_refused() -> None:
    key = os.urandom(32)
    v = ao_auth.AoVerifier(key, "fl")
    now = time.time_ns()
    old = now - ao_auth.FRESH_PAST_NS - 1
    assert v.check_batch(_wire(_batch(key, old)), now).startswith("stale")
    ahead = now + ao_auth.FRESH_FUTURE_NS + 1
    assert v.check_batch(_wire(_batch(key, ahead)), now).startswith("future")


def test_one_set_command_tag_binds_fleet_set_and_value() -> None:
    key = os.urandom(32)
    v = ao_auth.AoVerifier(key, "fl")
    now = time.time_ns()
    mac = ao_auth.ao_mac(key, "fl", 4, 9, now, 6.25)
    m = wire.DaqAo(set_id=4, seq=9, t_ns=now, voltage_v=6.25, mac=mac)
    m = wire.decode_for_key(wire.daq_ao_key("fl", 4), wire.encode(m))
    assert v.check_ao(m, now) is None
    assert v.check_ao(m, now).startswith("replayed")
    other_fleet = ao_auth.AoVerifier(key, "fm")  # the same key file name in another fleet
    assert other_fleet.check_ao(m, now).startswith("bad_mac")
    forged = wire.DaqAo(set_id=4, seq=10, t_ns=now + 1, voltage_v=7.0, mac=mac)
    assert v.check_ao(forged, now + 1).startswith("bad_mac")


def test_mac_field_is_in_the_schema_and_validated() -> None:
    for cls in ("daq_ao", "daq_ao_batch"):
        props = wire.json_schema(cls)["properties"]
        assert "mac" in props and "pattern" in props["mac"], props.get("mac")
    with pytest.raises(ValueError, match="mac"):
        wire.decode(
            "daq_ao",
            b'{"schema":"sma.daq_ao/1","set_id":1,"seq":1,"t_ns":1,"voltage_v":1.0,"mac":"zz"}',
        )


def test_a_damaged_key_file_is_a_clear_error(tmp_path, monkeypatch) -> None:
    """Binary junk, a directory in the key's place, or a bad fleet name: AoKeyError naming
    the path, never a traceback from the decoder."""
    monkeypatch.setenv(ao_auth.ENV_DIR, str(tmp_path / "keys"))
    path = ao_auth.key_path("f1")
    path.parent.mkdir(mode=0o700, parents=True)
    path.write_bytes(b"\xff\xfe\x00junk")
    path.chmod(0o600)
    with pytest.raises(ao_auth.AoKeyError, match="hex key"):
        ao_auth.load_or_create("f1")
    path.unlink()
    path.mkdir(mode=0o700)
    with pytest.raises(ao_auth.AoKeyError, match="not a regular file"):
        ao_auth.load_or_create("f1")
    with pytest.raises(ao_auth.AoKeyError):
        ao_auth.load_or_create("bad fleet/name")
